# A tiny dataset for tests and smoke runs: 320 x 240 frames (CAMERA intrinsics halved), few objects.
# Paths are relative to the working directory; tests point `meshes` at a library they build.
data:
  meshes: data/meshes
  seed: 0
  splits:
    train: {frames: 12}         # two scene folders: 00000 (10 frames) and 00001 (2 frames)
    val: {frames: 3, instances: val}
  camera:
    width: 320
    height: 240
    fx: 288.75
    fy: 288.75
    cx: 159.5
    cy: 119.5
  scene:
    min_objects: 3
    max_objects: 5
    max_distractors: 2
    clutter: [2, 4]
  output: {png_compression: 1, float_nocs: true, handle_min_pixels: 8}
