# The shipped default since 2026-12-25 (issues 11 and 13; README, "The default now"): the
# per-frame default before it (cpu_v2vam_elcrn_frame_cleannorm: the intact curriculum drawn per
# frame, clean-channel statistics) fine-tuned as cpu_v2vam_elcrn_known_mixed - each CAV feature takes Lossy or the
# packet channel, half and half, the repair told the packet rows' erasures - so one model serves
# both channels. Why: the per-frame default keeps 81 % of its ideal-channel gain at 20 %
# Bernoulli fragment loss (study v3, twin test, seeds 0 and 2), the erasure-aware fine-tune of the
# earlier default 90 % (seed 0). The quarter of frames drawn intact covers both channels' rows of
# a frame (channel.offline.channel_step, mode "mixed").
base: cpu_v2vam_elcrn_known_mixed.yaml
name: cpu_v2vam_elcrn_frame_known_mixed
description: "Ours, per-frame curriculum and clean-channel statistics, known erasures, fine-tuned on Lossy and the packet channel mixed"
channel: {train_ideal_unit: frame}
fusion: {clean_norm: true, clean_norm_share: 0.95}
