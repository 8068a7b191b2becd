# V2VAM + LCRN without the uncertainty term (ablation of our uncertainty design)
base: cpu_base.yaml
name: cpu_v2vam_lcrn_nounc
description: "V2VAM + LCRN without the uncertainty term (ablation of our uncertainty design)"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: false}
lcrn: {enabled: true, uncertainty: false}
