# The paper's setting, for a GPU: 6D-ViT at its published size (46,695,764 parameters), 256 x 256
# crops, 1024 points and prior points, Adam 1e-4 halved every 20 epochs, 100 epochs of 1500
# iterations at batch 32 (SPD's epoch), on CAMERA-scale data: 1085 / 184 instances
# (about CAMERA's train / val model counts) in 275k / 25k frames. Render the frames with a job
# array first (`datagen render --config configs/paper.yaml --shard I --num-shards N --out data/paper`).
# To train on the real CAMERA25 / REAL275 instead, set train.sources and eval.source, e.g.
#   train: {sources: [{kind: camera, root: /data/NOCS, split: train, weight: 3},
#                     {kind: real, root: /data/NOCS, split: train, weight: 1}]}
#   eval: {source: {kind: real, root: /data/NOCS, split: test}}
name: paper
dataset: data/paper
data:
  meshes: data/meshes-paper
  seed: 0
  splits:
    train: {frames: 275000}
    val: {frames: 25000, instances: val}
  camera: {width: 640, height: 480, fx: 577.5, fy: 577.5, cx: 319.5, cy: 239.5}
meshes: {train: 181, val: 31, seed: 0}
priors: {source: build, per_category: 100, iterations: 30}
model: {rgb: pixelformer, point: pointformer, variant: paper, img_size: 256, n_pts: 1024, nv_prior: 1024}
train:
  epochs: 100
  batch_size: 32
  iters_per_epoch: 1500
  lr: 1.0e-4
  lr_step_epochs: 20
  lr_gamma: 0.5
  weight_decay: 1.0e-6
  loss: {cd: 5.0, cor: 1.0, deform: 1.0, spar: 1.0e-4}   # SPD's code: deform 0.01
  workers: 8
  device: auto
  val_frames: 200
eval: {split: val, source: {kind: synthetic, split: val}, batch_size: 64, box_images: 6}
# The detection stage the paper scores on (NOCS: a ResNet-101-FPN Mask R-CNN): torchvision's ResNet-50-FPN
# Mask R-CNN at 640 x 480, from scratch (GroupNorm) unless detector.weights names a torchvision weights file;
# the 1x schedule of torchvision's detection references (SGD 0.02 at batch 16, x 0.1 late), in epochs of CAMERA.
detector:
  backbone: resnet50
  width: 640
  height: 480
  epochs: 12
  batch_size: 16
  optimizer: sgd
  lr: 0.02
  momentum: 0.9
  weight_decay: 1.0e-4
  warmup_iters: 1000
  lr_step_epochs: 8
  lr_gamma: 0.1
  workers: 8
  rpn_post_nms_train: 2000      # torchvision's defaults
  box_batch_per_image: 512
  max_detections: 100
  min_score: 0.5
