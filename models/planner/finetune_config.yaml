# Fine-tuning a trained planner on added data (vlfly train model --init MODEL --config this ...):
model: vint_lite          # vint_lite (EfficientNet-Lite0, ImageNet init) or vint (B0, scratch)
pretrained: true          # ImageNet encoder weights (vint_lite only)
freeze_obs_encoder: true  # observation encoder stays ImageNet; its features are cached once
train_obs_blocks: 0       # its last N blocks and head trained on cached maps (tried 5; model card)
encoding_size: 256        # token width (upstream 512); 256 keeps the committed file small
checkpoint_dtype: float16 # the written model file (training itself is float32)
lr: 1.0e-4                # half of training's: the weights are trained already
weight_decay: 1.0e-2
batch_size: 32
steps: 4000               # fine-tunes 2 and 3 (fine-tune 1: 5000, decay from 1500)
lr_decay_start: 1000      # constant lr until here, then cosine down to lr * lr_final_fraction
lr_final_fraction: 0.1
context: 5                # past frames besides the current one
len_traj_pred: 5
min_dist: 0
max_dist: 20              # goal frames ahead, positives
p_static_context: 0.15    # share of samples whose last context frames repeat the current one
start_samples: 0          # copies of expert take-off frames (tried with 1 and 4; model card)
p_flip: 0.0               # share of left-right mirrored samples (tried with 0.5; model card)
p_negative: 0.1           # goal from another trajectory: distance 20, actions masked
negative_distance: 20
alpha: 0.5                # loss = alpha*1e-2*dist_MSE + (1-alpha)*action_MSE
waypoint_spacing_m: null  # null: read dataset.json (expert speed / frame rate)
seed: 0
num_workers: 0
threads: 2                # torch intra-op threads on CPU
log_every: 10
checkpoint_every: 250
