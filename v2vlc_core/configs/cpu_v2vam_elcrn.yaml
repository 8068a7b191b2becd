# Ours, the default: V2VAM + element-aware LCRN (models/lcrn.py ElementLCRN), Scheme II.
# Differences from the paper's method (cpu_v2vam_lcrn, kept as the faithful row), each ablated:
# - the repair predicts per element whether it arrived intact (BCE against the channel's mask),
#   keeps intact elements and fills lost ones from intact neighbours (lcrn.design: element);
# - its uncertainty is the predicted share of intact channels per location, and the inter
#   branch's softmax has a null key, so a fully lost CAV adds ~nothing (fusion.null_key);
# - a CAV whose predicted intact share is below 0.2 is not fused at all (fusion.min_intact_share;
#   the first version, 8 epochs, gained nothing from CAVs at p >= 0.9 and lost up to 0.02 there);
# - it starts from the Scheme I V2VAM (encoder, fusion, head: trained to cooperate on clean
#   features) and is fine-tuned under Lossy for 16 epochs, a quarter of the training CAV features
#   arriving intact and the rest with p ~ U[0,1] (train.init_from, channel.train_ideal_share;
#   the first version, U[0,1] only, was tuned to mid p: its AP@0.7 at p = 0 was below that at
#   p = 0.1-0.3).
base: cpu_base.yaml
name: cpu_v2vam_elcrn
description: "Ours: V2VAM + element-aware LCRN, fine-tuned from Scheme I V2VAM (the default)"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: true, null_key: true, min_intact_share: 0.2}
lcrn: {enabled: true, uncertainty: true, design: element}
loss: {repair_weight: 1.0, mask_weight: 1.0}
channel: {train_ideal_share: 0.25}
train: {epochs: 16, lr: 0.001, lr_step_epochs: 12, init_from: v2vlc_core/checkpoints/cpu_v2vam__ideal.pt}
