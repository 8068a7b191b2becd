# AveFuse + LCRN (ablation)
base: cpu_base.yaml
name: cpu_avefuse_lcrn
description: "AveFuse + LCRN (ablation)"
fusion: {method: avefuse, uncertainty: false}
lcrn: {enabled: true, uncertainty: false}
