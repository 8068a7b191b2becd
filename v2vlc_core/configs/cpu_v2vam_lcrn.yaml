# The paper's method: LCRN repair + V2VAM with uncertainty-aware inter-vehicle attention (the default)
base: cpu_base.yaml
name: cpu_v2vam_lcrn
description: "The paper's method: LCRN repair + V2VAM with uncertainty-aware inter-vehicle attention (the default)"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: true}
lcrn: {enabled: true, uncertainty: true}
