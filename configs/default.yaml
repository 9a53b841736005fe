# The demo's dataset. `datagen render` reads only the `data:` section; the pipeline adds its
# `model:`, `train:` and `eval:` sections to this file. Paths are relative to the working directory.
data:
  meshes: data/meshes          # datagen meshes --out data/meshes (train and val instances)
  seed: 0
  splits:
    train: {frames: 300}        # CAMERA-style frames of the library's train instances
    val: {frames: 60, instances: val}
  camera:                       # CAMERA intrinsics
    width: 640
    height: 480
    fx: 577.5
    fy: 577.5
    cx: 319.5
    cy: 239.5
    distance: [0.55, 1.1]
    elevation_deg: [20.0, 70.0]
  scene:
    support: random             # table or floor
    min_objects: 3
    max_objects: 10
    min_distractors: 0
    max_distractors: 3
    frames_per_layout: 10       # one layout per scene folder, a new viewpoint per frame
  noise: {enabled: false}
  background: {mode: room}
  output: {png_compression: 1, float_nocs: false}
