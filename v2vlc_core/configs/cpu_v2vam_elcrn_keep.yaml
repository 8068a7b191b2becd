# Ours with Scheme I V2VAM's fusion and head kept: the default (cpu_v2vam_elcrn) with one change -
# fine-tuned under Lossy, only the repair (lcrn), the uncertainty's scale and the inter branch's
# null-key logits train; the encoder, V2VAM's attention and fuse conv and the head stay those of
# the Scheme I V2VAM it starts from (train.trainable; their batch norms keep its statistics).
# Why (measured on the default, seed 0, held-out split, ideal channel): its repair passes a clean
# feature through (correlation 0.999 with it) and at AP@0.5 it matches Scheme I V2VAM (0.778 /
# 0.776), but its AP@0.7 there is 0.473 against Scheme I's 0.583 and below its own 0.538 under
# Lossy: fine-tuning fusion and head on mostly damaged CAV features costs the clean path its
# localisation. Kept fixed, the clean path is Scheme I's by construction. Seed 0 (study v3): ideal
# AP@0.7 +0.030 test / +0.096 held-out over the default, but 0.02-0.04 below it under Lossy.
# Most of the default's clean-path loss turned out to be its fusion batch norm's running
# statistics alone (bench/probe_fusion_norm.py; README, "Probe: the dip is ...").
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_keep
description: "Ours, Scheme I V2VAM's fusion and head kept (only the repair, the uncertainty scale and the null keys train)"
train: {trainable: [lcrn, fusion.uncertainty_alpha, "fusion.inter_att.blocks.*.null_logit"]}
