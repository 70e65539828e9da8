#!/bin/sh
# The grasp half of the variants study (issue #13), as it ran: the shipped file, no overrides.
pipeline run pipelines/quick-variants.yaml
pipeline export pipelines/quick-variants.yaml effect.table -o compare.csv
pipeline export pipelines/quick-variants.yaml 'pg.log[*]' -o log_pg.csv
pipeline export pipelines/quick-variants.yaml 'plain.log[*]' -o log_plain.csv
python3 tools/study_table.py compare.csv log_pg.csv log_plain.csv > table.md
