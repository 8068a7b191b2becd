# V2VAM without inter-vehicle attention (ablation)
base: cpu_base.yaml
name: cpu_v2vam_wo_inter
description: "V2VAM without inter-vehicle attention (ablation)"
fusion: {method: v2vam, intra: true, inter: false, uncertainty: false}
