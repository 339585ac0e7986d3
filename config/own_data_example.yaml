# Overlay template: run the workflow on your own BVH motion capture instead of the bundled set.
#   snakemake --cores 2 --configfile config/own_data_example.yaml
# Copy this file, point `root` and `sheet` at your data, and describe the source skeleton.
results: results/own
datasets:
  cmu:
    enabled: false            # switch the bundled default dataset off
  mydata:
    format: bvh
    root: resources/cmu       # folder the sheet's `file` column is relative to
    sheet: resources/cmu/samples.tsv
    skeletons:
      daz: {joint_map: daz, length_unit_m: 0.01, up_axis: y, drop_first_frame: true}
      cmu_mb: {joint_map: cmu_mb, length_unit_m: 0.056444, up_axis: y, drop_first_frame: true}
      cmu_max: {joint_map: cmu_max, length_unit_m: 0.056444, up_axis: y, drop_first_frame: false}
