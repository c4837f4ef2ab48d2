# The pipeline DAG. Each stage names:
#   module   the Python module whose run(ctx) builds the stage's outputs
#   deps     upstream stages whose committed outputs it reads
#   inputs   profile keys whose values are files or folders (hashed by content)
#   params   profile keys it reads (a section name covers all its keys)
#   outs     what it commits inside runs/<run>/<stage>/
#   when     (optional) a boolean profile key that switches the stage on
#   options  (optional) command-line options of its own command, each setting a profile key
# A stage reruns when its command, upstream fingerprints, input contents, params or code change.
stages:
  ingest:
    help: Teleop logs (MCAP) and videos -> per-embodiment episode stores (Zarr) and the episodes table.
    module: xskill.stages.ingest
    inputs: [ingest.teleop, ingest.videos]
    params: [sim.camera, ingest]
    outs: [robot.zarr, human.zarr, episodes.parquet, report.md]
    options:
      teleop: {param: ingest.teleop, kind: paths, help: ".mcap teleop logs or folders of them (replaces the profile's list)"}
      videos: {param: ingest.videos, kind: paths, help: "video files or folders (replaces the profile's list)"}
      embodiment: {param: ingest.video_embodiment, kind: text, help: "embodiment of the videos"}
      skip-bad: {param: ingest.skip_bad, kind: flag, help: "ingest the good files and report the bad ones instead of failing"}
  augment:
    help: Training-resolution frames, low-dimensional statistics and a preview of the random augmentations.
    module: xskill.stages.augment
    deps: [ingest]
    params: [seed, augment]
    outs: [robot.zarr, human.zarr, stats.json, preview.png]
