# Recorded on 2026-12-17 at commit adb9723 (figures and exports at a2640d2), 2-core AMD EPYC (AVX2), dev profile (opt-level 3 for the
# workspace's dependencies), other builds sharing the cores (load 4-8): 24 min 40 s wall, 14 min 40 s CPU.
cargo build --bin pipeline --features test-stages
./target/debug/pipeline run pipelines/video-quick.yaml
python3 tools/video_probes.py results/video-quick
python3 tools/video_sharpness.py results/video-quick predictions_cdna predictions_cdna_l2
