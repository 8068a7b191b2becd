# Ablation of the default's uncertainty: cpu_v2vam_elcrn without the uncertainty-aware inter
# attention (no logit bias, no pass-through gate, no null key); the repair is unchanged.
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_nounc
description: "Ours without the uncertainty-aware inter-vehicle attention (ablation)"
fusion: {uncertainty: false, null_key: false}
