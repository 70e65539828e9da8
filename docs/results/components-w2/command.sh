pipeline run pipelines/components.yaml --set meshes.path=../shared/data/kit --set gan.g_widths=[128,64,32] --set gan.d_widths=[32,64,128] --set gan.lr_g=0.001 --set gan.lr_d=0.0002 --set gan.d_first_batch_norm=false --set plain.g_widths=[128,64,32] --set plain.d_widths=[32,64,128] --set plain.lr_g=0.001 --set plain.lr_d=0.0002 --set plain.d_first_batch_norm=false --set pg.lr_g=0.001 --set pg.lr_d=0.0002
# The components at the checkpoint both branches start from (175.6 per object), with the gan
# checkpoint exported from the run's cache:
#   pipeline export pipelines/components.yaml gan.checkpoint -o gan.safetensors <the --set above>
#   pipeline exec sample --input checkpoint=gan.safetensors --set count=567 --out e1
#   pipeline exec remesh --input voxels=e1/voxels.parquet --out e2
#   pipeline exec components --input meshes=e2/meshes.parquet --out e3
# Voids and pieces (tools/voids.py) of the exported sample_pg.voxels, sample_plain.voxels,
# data.voxels and e1/voxels.parquet:
#   pg     pieces 40.83 (35.97 of 1-2 voxels), enclosed voids 152.99
#   plain  pieces 34.62 (30.14 of 1-2 voxels), enclosed voids 147.77
#   data   pieces 1.11 (0.02 of 1-2 voxels), enclosed voids 0.00 (the KIT objects + 3 thin ones)
#   start  pieces 42.40 (35.76 of 1-2 voxels), enclosed voids 165.58
