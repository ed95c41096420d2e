# ViNT training on sitl.datagen demonstrations (vlfly train model --config ... --data ...).
model: vint_lite          # vint_lite (EfficientNet-Lite0, ImageNet init) or vint (B0, scratch)
pretrained: true          # ImageNet encoder weights (vint_lite only)
freeze_obs_encoder: true  # observation encoder stays ImageNet; its features are cached once
train_obs_blocks: 0       # its last N blocks and head trained on cached maps (tried 5; model card)
encoding_size: 256        # token width (upstream 512); 256 keeps the committed file small
checkpoint_dtype: float16 # the written model file (training itself is float32)
lr: 2.0e-4                # AdamW (upstream config/vint.yaml: 5e-4 at batch 256)
weight_decay: 1.0e-2
batch_size: 32
steps: 10000
lr_decay_start: 6500      # constant lr until here, then cosine down to lr * lr_final_fraction
lr_final_fraction: 0.1
context: 5                # past frames besides the current one
len_traj_pred: 5
min_dist: 0
max_dist: 20              # goal frames ahead, positives
p_negative: 0.1           # goal from another trajectory: distance 20, actions masked
negative_distance: 20
alpha: 0.5                # loss = alpha*1e-2*dist_MSE + (1-alpha)*action_MSE
waypoint_spacing_m: null  # null: read dataset.json (expert speed / frame rate)
seed: 0
num_workers: 0
threads: 2                # torch intra-op threads on CPU
log_every: 10
checkpoint_every: 250
