# V2VAM without repair: intra + inter criss-cross attention
base: cpu_base.yaml
name: cpu_v2vam
description: "V2VAM without repair: intra + inter criss-cross attention"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: false}
