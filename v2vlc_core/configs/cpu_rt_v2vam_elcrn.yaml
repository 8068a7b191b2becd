# Ours (cpu_v2vam_elcrn: V2VAM + element-aware LCRN) at the CPU real-time scale, fine-tuned from
# the Scheme I cpu_rt_v2vam: the runtime graph's default candidate (scenarios/, v2vlc bench runtime)
base: cpu_rt_base.yaml
name: cpu_rt_v2vam_elcrn
description: "Ours at CPU real-time scale: V2VAM + element-aware LCRN, fine-tuned from cpu_rt_v2vam"
fusion: {method: v2vam, intra: true, inter: true, uncertainty: true, null_key: true, min_intact_share: 0.2}
lcrn: {enabled: true, uncertainty: true, design: element}
loss: {repair_weight: 1.0, mask_weight: 1.0}
channel: {train_ideal_share: 0.25}
train: {epochs: 16, lr: 0.001, lr_step_epochs: 12, init_from: v2vlc_core/checkpoints/cpu_rt_v2vam__ideal.pt}
