# The demo (`make demo`): 24 procedural instances per category for training and 6 unseen ones for
# evaluation, 600 + 100 CAMERA-style frames, the lite 6D-ViT and the depth detector, each trained for a
# fixed number of steps. `datagen render` reads only the `data:` section. Paths are relative to the
# working directory.
name: default
dataset: data/default
meshes: {train: 24, val: 6, seed: 0}
priors: {source: build, per_category: 24, iterations: 30}
# lite 6D-ViT, 64 x 64 crops, 256 points and 256 prior points (a farthest-point subset of each prior): the
# softmax over fewer prior points sharpens sooner, and the small inputs train 1.9 x the samples per second of
# 96 px / 512 points at batch 16 (45-47 against 22-27 on two threads, same machine), with at least the same
# accuracy in a 7-minute pair (BENCHMARKS.md, "Accuracy per CPU-hour").
model: {rgb: pixelformer, point: pointformer, variant: lite, img_size: 64, n_pts: 256, nv_prior: 256}
train:
  epochs: 7
  batch_size: 32
  # SPD's code's deformation weight (0.01), not the paper's 1.0: under 1.0 the mean-L2 penalty holds the
  # deformation at |D| ~ 5e-4 (the reconstruction is the prior); at 0.01 it deforms, and a 7-minute pair
  # scored 3D50 52.6 against 50.9, 10 deg 5 cm 25.7 against 17.8 (BENCHMARKS.md)
  loss: {deform: 0.01}
  iters_per_epoch: 100
  lr: 1.0e-3                  # the paper's 1e-4 is for 100 epochs; 10 x for a 10-minute run (2x faster early)
  lr_step_epochs: 4
  lr_gamma: 0.5
  # every training instance decoded once (16 s for the 600 frames), samples built in the training process:
  # at 96 px the same samples at 22-24 instead of 14-16 samples/s (BENCHMARKS.md, input path)
  instance_cache: true
  workers: 0
  val_frames: 20
  # 7 x 100 steps: the same run on any machine (time_budget_min, in minutes, would end it by the clock instead)
  time_budget_min: 0
# The detector: depth segments above the support plane, each classified from its RGB-D crop
# (pipelines/detection/depth_detector.py; BENCHMARKS.md, "Detection"). 4 x 130 steps of 64 crops, fp32.
detector:
  kind: depth
  crop: 64                      # px, the classifier's input side
  classifier_width: 32
  epochs: 4
  iters_per_epoch: 130
  batch_size: 64
  optimizer: adamw
  lr: 2.0e-3
  weight_decay: 1.0e-4
  schedule: cosine              # warm-up over 5 % of the steps, then a cosine decay that ends with them
  workers: 2                    # processes that cut the training frames into samples
  min_score: 0.5
# scale_check: Umeyama's scale checked against the depth image (pipelines/pose/scale_check.py; not in the paper).
# An 8-minute network cannot yet tell camera and mug orientations apart, its NOCS estimate of them collapses
# towards the model's middle and Umeyama's scale comes out about 3 x. size_range (default true) keeps the
# checked scale within the category's training sizes, widened by a quarter (pipelines/pose/size_prior.py). On the
# seed-0 demo: 208 scale failures of 575 poses without the check, 16 with the depth alone, 0 within the
# sizes; 3D50 40.5 / 60.5 / 60.9 (BENCHMARKS.md, "Scale failures").
# refine: each pose then refined against the observed points and the depth, a search over the heading about
# the model's up axis and ICP with the checked scale kept (pipelines/pose/refine.py; not in the paper). The
# network learns camera and mug headings last (the lens, the handle); the points show them. On the three
# earlier demo checkpoints (600 steps each): 3D50 54.8-58.6 -> 64.2-70.8, 10°5cm 26.3-28.3 -> 44.6-50.0
# (BENCHMARKS.md, "The depth refinement"). refine_span_deg: the laptop's search stays within a quarter turn
# of the network's heading: its half turn swaps base and lid, and ICP from there fits the swapped laptop as
# well; on the seventh session's three demo checkpoints laptop 3D50 32-56 -> 49-68, the mean 3D50 +2.0-2.8.
eval: {split: val, source: {kind: synthetic, split: val}, batch_size: 32, box_images: 6, scale_check: true,
       refine: true, refine_span_deg: {laptop: 90}}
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
