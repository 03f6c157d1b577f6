# Train on COCO (or any image folder): set data.image_dir (and data.val_image_dir).
# python -m stn_stab.fit --config configs/fit.yaml
# For DDP change only trainer.strategy / devices / num_nodes, e.g. strategy: ddp, devices: 2.
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  strategy: auto
  num_nodes: 1
  precision: 32-true
  max_steps: 100000
  max_epochs: -1
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 8
  log_every_n_steps: 50
  reload_dataloaders_every_n_epochs: 1
  gradient_clip_val: 1.0
  default_root_dir: runs/fit_coco
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/fit_coco
      name: alignment
  callbacks:
    - class_path: callbacks.alignment_preview.AlignmentPreview
      init_args:
        num_pairs: 6
    - class_path: callbacks.export_weights.ExportWeights     # <log_dir>/stn_default.pt
    - class_path: callbacks.checkpoint.StepCheckpoint
      init_args:
        every_n_train_steps: 500
        save_top_k: -1
        save_last: true
        filename: "step{step:07d}"
        auto_insert_metric_name: false
model:
  net:
    class_path: stn_stab.motion.localization.LocalizationNet
    init_args:
      parameterization: corners
      widths: [16, 32, 64, 96]
      hidden: 256
      output_scale: 0.1
  lr: 0.002
  weight_decay: 0.0001
data:
  val_image_dir: /path/to/coco/val2017
  image_dir: /path/to/coco/train2017   # any folder of images
  num_procedural_images: 2000   # unused with image_dir
  procedural_height: 192
  train_length: 32000
  val_length: 512
  jitter:
    max_angle_deg: 3.0
    max_shift_frac: 0.08
    max_log_scale: 0.05
    max_perspective_frac: 0.015
    small_fraction: 0.3
    small_factor: 0.2
  photometric: true
  batch_size: 64
  num_workers: 8
  seed: 0
