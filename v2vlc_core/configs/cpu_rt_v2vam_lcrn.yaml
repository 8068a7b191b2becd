# The paper's method (LCRN repair + V2VAM, uncertainty-aware) at the CPU real-time scale: the
# runtime graph's default checkpoint (scenarios/, v2vlc bench runtime)
base: cpu_rt_base.yaml
name: cpu_rt_v2vam_lcrn
description: "LCRN + V2VAM at CPU real-time scale (the runtime's default)"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: true}
lcrn: {enabled: true, uncertainty: true}
