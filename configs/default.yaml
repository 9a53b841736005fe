# The demo (`make demo`): 24 procedural instances per category for training and 6 unseen ones for
# evaluation, 600 + 100 CAMERA-style frames, the lite 6D-ViT and the depth detector, each trained for a
# fixed number of steps. `datagen render` reads only the `data:` section. Paths are relative to the
# working directory.
name: default
dataset: data/default
meshes: {train: 24, val: 6, seed: 0}
priors: {source: build, per_category: 24, iterations: 30}
# the lite 6D-ViT on 64 px crops, 256 points, 256 prior points (docs/recipes.md, "Input size")
model: {rgb: pixelformer, point: pointformer, variant: lite, img_size: 64, n_pts: 256, nv_prior: 256}
train:
  epochs: 7                   # x iters_per_epoch: 700 steps
  iters_per_epoch: 100
  batch_size: 32
  loss: {deform: 0.01}        # SPD's code's deformation weight, not the paper's 1.0 (docs/recipes.md)
  lr: 1.0e-3                  # 10 x the paper's, for a short run
  lr_step_epochs: 4           # halved after 400 steps
  lr_gamma: 0.5
  instance_cache: true        # every training instance decoded once, samples drawn from it
  workers: 0
  val_frames: 20              # quick validation after each epoch
  time_budget_min: 0          # minutes; 0: the run is its steps, the same on any machine
# the depth detector: segments above the support plane, classified from RGB-D crops (docs/recipes.md, "Detector")
detector:
  kind: depth
  crop: 64                    # px, the classifier's input side
  classifier_width: 32        # channels of its first block
  epochs: 4                   # x iters_per_epoch: 520 steps
  iters_per_epoch: 130
  batch_size: 64              # crops
  optimizer: adamw
  lr: 2.0e-3
  weight_decay: 1.0e-4
  schedule: cosine            # warm-up over 5 % of the steps, then a cosine decay that ends with them
  workers: 2                  # processes that cut the training frames into samples
  min_score: 0.3              # detections below it do not reach the pose network (the mAP ranks the rest)
# scale_check: Umeyama's scale checked against the depth, within the training sizes; refine: a heading search
# and ICP against the observed points, about the support plane's normal for the upright categories
# (eval.refine_support, on by default); the laptop's search within a quarter turn; reject_frayed: the masks'
# frayed edges (depth the sensor took from behind the object) left out of the pose network's points (docs/recipes.md)
eval: {split: val, source: {kind: synthetic, split: val}, batch_size: 32, box_images: 6, scale_check: true,
       refine: true, refine_span_deg: {laptop: 90}, reject_frayed: true}
data:
  meshes: data/meshes          # datagen meshes --out data/meshes (train and val instances)
  seed: 0
  splits:
    train: {frames: 600}        # CAMERA-style frames of the library's train instances
    val: {frames: 100, instances: val}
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
    frames_per_layout: 5        # a layout per half scene folder, a new viewpoint per frame
  noise: {enabled: false}
  background: {mode: room}
  output: {png_compression: 1, float_nocs: false}
