# Train the STN localisation network on the built-in procedural images, on CPU, offline.
# python -m stn_stab.fit --config configs/fit.yaml    (or: python -m stn_stab.train fit|validate|test --config ...)
# For DDP change only trainer.strategy / devices / num_nodes, e.g. strategy: ddp, devices: 2.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  strategy: auto
  num_nodes: 1
  precision: bf16-mixed
  max_steps: 4000
  max_epochs: -1
  max_time: "00:01:10:00"
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 8
  log_every_n_steps: 50
  reload_dataloaders_every_n_epochs: 1
  gradient_clip_val: 1.0
  default_root_dir: runs/fit
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/fit
      name: alignment
  callbacks:
    - class_path: callbacks.alignment_preview.AlignmentPreview
      init_args:
        num_pairs: 6
    # the package's weights format, written to the logger's version dir (runs/fit/alignment/version_N/stn_default.pt)
    - class_path: callbacks.export_weights.ExportWeights
    # resumable checkpoints (version_N/checkpoints/): every 500 steps and last.ckpt at the end;
    # resume with `python -m stn_stab.train fit --config configs/fit.yaml --ckpt_path .../last.ckpt`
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
  image_dir: null
  num_procedural_images: 2000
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
  num_workers: 1
  seed: 0
