# The data of the second system (specs/video.md, seed 003): pushing videos from the 2-D top-down
# simulator in the three splits of the original robot-pushing data (push_train, push_testseen,
# push_testnovel). 30 frames a sequence at 10 frames a second, 64x64 RGB, 1-4 objects; test_novel
# has held-out shape families, palette and textures. The video models that train on it come
# later; this pipeline only simulates (about 12 KB a frame before compression).
name: video-data
seed: 3
stages:
  train:
    kind: push_sim
    with: { sequences: 512, split: train }
  test_seen:
    kind: push_sim
    with: { sequences: 128, split: test_seen }
  test_novel:
    kind: push_sim
    with: { sequences: 128, split: test_novel }
outputs:
  train.frames: results/video/frames_train.parquet
  test_seen.frames: results/video/frames_test_seen.parquet
  test_novel.frames: results/video/frames_test_novel.parquet
