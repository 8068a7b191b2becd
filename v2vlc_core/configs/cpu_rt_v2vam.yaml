# V2VAM without repair at the CPU real-time scale, trained in Scheme I: the start of the runtime's
# default (cpu_rt_v2vam_elcrn is fine-tuned from it, as cpu_v2vam_elcrn from cpu_v2vam)
base: cpu_rt_base.yaml
name: cpu_rt_v2vam
description: "V2VAM without repair at CPU real-time scale (Scheme I start of the runtime default)"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: false}
