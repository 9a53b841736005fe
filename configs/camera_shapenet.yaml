# CAMERA-style frames of the six NOCS categories from a user's ShapeNetCore copy (v1 or v2, which cannot be
# shipped): set `shapenet:` below to its root, the folder that holds 02876657/, 02880940/, ... Then
#     pipeline run train-eval --config configs/camera_shapenet.yaml
# renders new layouts of ShapeNet's models (the source of CAMERA25's instances, in NOCS's axes and SPD's mug
# frame), builds the priors from them, trains and evaluates as the demo does. `datagen render --config
# configs/camera_shapenet.yaml --shard auto` renders it at any scale on a cluster (CAMERA25 has 275k frames:
# --set data.splits.train.frames=275000). `val:` / `test:` / `train:` lists of model ids under an entry choose
# the models of each split (e.g. NOCS's CAMERA lists); without them a seeded draw puts val_fraction in val.
name: camera_shapenet
dataset: data/camera_shapenet
meshes: {train: 80, val: 10, seed: 0}      # per category: ShapeNetCore v1 has 108 cans
priors: {source: build, per_category: 50, iterations: 30}   # the means of 50 train models each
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
# (eval.refine_support, on by default); the laptop's search within a quarter turn (docs/recipes.md)
eval: {split: val, source: {kind: synthetic, split: val}, batch_size: 32, box_images: 6, scale_check: true,
       refine: true, refine_span_deg: {laptop: 90}, reject_frayed: true}
data:
  meshes: data/meshes_shapenet # the library of these instances: never the procedural one (one source a name)
  seed: 0
  splits:
    train: {frames: 3000}       # CAMERA-style frames of the library's train instances
    val: {frames: 300, instances: val}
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
  categories:                   # the six NOCS names, their symmetries, sizes and class ids: NOCS's six
    - {name: bottle, shapenet: &shapenet data/ShapeNetCore, val_fraction: 0.1}
    - {name: bowl, shapenet: *shapenet, val_fraction: 0.1}
    - {name: camera, shapenet: *shapenet, val_fraction: 0.1}
    - {name: can, shapenet: *shapenet, val_fraction: 0.1}
    - {name: laptop, shapenet: *shapenet, val_fraction: 0.1}
    - {name: mug, shapenet: *shapenet, val_fraction: 0.1}
