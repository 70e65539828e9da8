# Run from docs/results/grasp-w4-2000's pipeline.yaml (outputs land in results/grasp-w4-2000/):
pipeline run docs/results/grasp-w4-2000/pipeline.yaml
# The same numbers as the shipped file with the grasp-w4 overrides at the paper's 2000 iterations:
#   pipeline run pipelines/grasp.yaml <the --set of ../grasp-w4/command.sh> --set gan.iterations=2000
# (gan2 resumes gan's checkpoint; a resumed train_gan continues the seeded noise and batches, so
# its first 500 log rows equal grasp-w4's log_plain.parquet row for row, checked with pyarrow).
# Built at 3f4a567 with --features openblas; 2-core Intel Xeon @ 2.0 GHz; prior and gan (1000
# iterations) cached from the grasp-w4 run; gan2 57 min (slowed by builds beside it), then pg
# 38 min and plain 31 min side by side, evaluation 20 s.
# Welch's t on the 567 + 567 scores: t = +1.63, p = 0.10; Mann-Whitney U p = 0.051.
