# The benchmarks (bench/accuracy.py, bench/detection.py; BENCHMARKS.md): 50 training and 10 unseen
# instances per category, 3000 + 300 frames. The recipe is the demo's (configs/default.yaml); the SPD
# baseline is this file with `--set model.rgb=psp --set model.point=mlp`; both train an hour by the clock
# on one core each (docs/recipes.md).
name: bench
dataset: data/bench
meshes: {train: 50, val: 10, seed: 0}
priors: {source: build, per_category: 50, iterations: 30}
model: {rgb: pixelformer, point: pointformer, variant: lite, img_size: 64, n_pts: 256, nv_prior: 256}
train:
  epochs: 100                 # the budget ends training first
  batch_size: 32
  loss: {deform: 0.01}
  iters_per_epoch: 100
  lr: 1.0e-3
  lr_step_epochs: 13
  lr_gamma: 0.5
  instance_cache: true        # bench/accuracy.py builds it before the timed runs
  workers: 0
  threads: 1
  val_frames: 30
  time_budget_min: 60
# The detector benchmark (bench/detection.py): the demo's depth detector on the 3000 training frames,
# 16 x 650 steps of 64 crops (about 10 passes over the samples; 4 x 650 held the frames of its own look but
# not those over photographs, BENCHMARKS.md), fp32.
detector:
  kind: depth
  crop: 64
  classifier_width: 32
  epochs: 16
  iters_per_epoch: 650
  batch_size: 64
  optimizer: adamw
  lr: 2.0e-3
  weight_decay: 1.0e-4
  schedule: cosine
  workers: 2
  min_score: 0.3
eval: {split: val, source: {kind: synthetic, split: val}, batch_size: 32, box_images: 6, scale_check: true,
       refine: true, refine_span_deg: {laptop: 90}, reject_frayed: true}
data:
  meshes: data/bench-meshes
  seed: 1
  splits:
    train: {frames: 3000}
    val: {frames: 300, instances: val}
  camera: {width: 640, height: 480, fx: 577.5, fy: 577.5, cx: 319.5, cy: 239.5,
           distance: [0.55, 1.1], elevation_deg: [20.0, 70.0]}
  scene:
    support: random
    min_objects: 3
    max_objects: 10
    min_distractors: 0
    max_distractors: 3
    frames_per_layout: 5
  noise: {enabled: false}
  background: {mode: room}
  output: {png_compression: 1, float_nocs: false}
