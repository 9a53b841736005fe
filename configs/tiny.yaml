# The tiny run for tests, CI and smoke runs: 320 x 240 frames (CAMERA intrinsics halved), few objects,
# a small lite model trained for a few steps (`pipeline run train-eval --config configs/tiny.yaml`,
# about a minute). Paths are relative to the working directory; tests point them into a tmp folder.
name: tiny
dataset: data/tiny
meshes: {train: 2, val: 2, seed: 0}
priors: {source: build, per_category: 2, iterations: 5}
model: {rgb: pixelformer, point: pointformer, variant: lite, img_size: 64, n_pts: 128}
train: {epochs: 2, batch_size: 4, iters_per_epoch: 2, workers: 0, val_frames: 2}
# a CPU detector at 160 x 120 for a few steps; min_score 0 so that its (poor) detections reach the pose network
detector: {backbone: resnet18, width: 160, height: 120, fpn_channels: 32, anchor_sizes: [8, 16, 32, 64, 128], epochs: 2, batch_size: 2, iters_per_epoch: 2, workers: 0,
           warmup_iters: 2, min_score: 0.0, max_detections: 8, rpn_post_nms_train: 200, box_batch_per_image: 64}
eval: {split: val, source: {kind: synthetic, split: val}, box_images: 2}
data:
  meshes: data/tiny-meshes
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
