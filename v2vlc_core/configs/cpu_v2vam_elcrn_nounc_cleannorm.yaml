# Ours without the uncertainty-aware attention, with clean-channel statistics for intact frames:
# cpu_v2vam_elcrn_nounc plus fusion.clean_norm (why: cpu_v2vam_elcrn_cleannorm.yaml). The
# uncertainty did not earn its place in two seeds (README); this row asks whether the default
# can drop it once its clean-channel statistics are fixed. Study v3 takes the nounc rows' own
# weights (epochs: 0): the difference to them is the statistics alone.
base: cpu_v2vam_elcrn_nounc.yaml
name: cpu_v2vam_elcrn_nounc_cleannorm
description: "Ours without the uncertainty, with clean-channel batch-norm statistics for frames that arrive intact"
fusion: {clean_norm: true, clean_norm_share: 0.95}
