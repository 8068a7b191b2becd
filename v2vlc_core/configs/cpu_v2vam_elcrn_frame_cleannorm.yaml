# The default until 2026-12-25, when its erasure-aware fine-tune (cpu_v2vam_elcrn_frame_known_mixed)
# replaced it: ours with its intact curriculum drawn per frame and clean-channel statistics for
# intact frames. Two changes to cpu_v2vam_elcrn, each measured in study v3 (README, "The held-out
# ideal channel"):
# - channel.train_ideal_unit: frame - the quarter of training frames that arrive intact is drawn
#   per frame (every CAV of it intact), not per CAV; drawn per CAV, a 4-CAV frame was all intact
#   0.25^4 of the time, so the fine-tune hardly saw the ideal channel whole;
# - fusion.clean_norm (why: cpu_v2vam_elcrn_cleannorm.yaml): V2VAM's batch norm keeps the trained
#   statistics for damaged frames and clean ones, calibrated after training, for intact frames.
# Study v3 trains the first as cpu_v2vam_elcrn__lossy__frame_ideal and takes its weights here
# with 0 epochs, so this row differs from that one by the statistics alone. Seeds 0 and 1:
# held-out ideal AP@0.7 +0.026 [+0.011, +0.041] over cpu_v2vam_elcrn_cleannorm, every other cell
# a tie or a gain (README, "The held-out ideal channel").
base: cpu_v2vam_elcrn_cleannorm.yaml
name: cpu_v2vam_elcrn_frame_cleannorm
description: "Ours, per-frame intact curriculum, clean-channel statistics for intact frames (the default before its erasure-aware fine-tune)"
channel: {train_ideal_unit: frame}
