# V2VAM without intra-vehicle attention (ablation)
base: cpu_base.yaml
name: cpu_v2vam_wo_intra
description: "V2VAM without intra-vehicle attention (ablation)"
fusion: {method: v2vam, intra: false, inter: true, uncertainty: false}
