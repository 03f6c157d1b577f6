# Stabilise every video of a folder on Lightning's predict loop (docs/batch.md).
# python -m stn_stab.batch --config configs/batch.yaml --data.inputs '[videos/]' --data.output_dir stable/
# One process per device: for DDP change only trainer.strategy / accelerator / devices / num_nodes, e.g.
# strategy: ddp, devices: 2 (CPU, gloo) or accelerator: gpu, devices: 4 (nccl).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  strategy: auto
  num_nodes: 1
  logger: false
  enable_checkpointing: false
  enable_model_summary: false
  enable_progress_bar: true
  use_distributed_sampler: true   # shards the files across ranks (predicting: no repeated items)
model:
  method: null                    # null: the stabilize command's default (homography-filter)
  filter_name: null               # null: the method's default filter; auto: picked per video
  level: null
  crop: null                      # null: the command's defaults, here and below
  crf: null
  frame_batch_size: null
  device: null                    # null: the rank's device (cuda:LOCAL_RANK on GPUs, else cpu)
  torch_threads: null             # null: Lightning's (cores / processes); 1 gives the same bytes for any count
data:
  inputs: []
  output_dir: stable
  manifest: null                  # null: OUTPUT_DIR/manifest.jsonl
  skip_done: true                 # resume: skip the files the manifest says are done
writer:
  manifest: null                  # null: the data module's
