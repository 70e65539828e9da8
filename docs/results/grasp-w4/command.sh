pipeline run pipelines/grasp.yaml --set gan.iterations=1000 --set gan.g_widths=[64,32,16] --set gan.d_widths=[16,32,64] --set gan.lr_g=0.001 --set gan.lr_d=0.0002 --set gan.d_first_batch_norm=false --set plain.g_widths=[64,32,16] --set plain.d_widths=[16,32,64] --set plain.lr_g=0.001 --set plain.lr_d=0.0002 --set plain.d_first_batch_norm=false --set pg.lr_g=0.001 --set pg.lr_d=0.0002
# Built at 15748b1 with --features openblas; 2-core Intel Xeon @ 2.0 GHz: gan 47 min, then pg 45 min and plain 36 min side by side.
# 1000 (not the paper's 2000) iterations before the branches, to fit one session.
# Welch's t on the 567 + 567 scores: t = -2.41, p = 0.016; Mann-Whitney U p = 0.038.
