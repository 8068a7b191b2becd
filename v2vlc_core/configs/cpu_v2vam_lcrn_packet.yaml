# The paper's method under packet loss (issue 13): V2VAM + the paper's LCRN, fine-tuned from the
# Lossy-trained V2VAM+LCRN on the link's packet channel offline, exactly as cpu_v2vam_elcrn_packet
# (raw float32 features in 1200-byte fragments, Bernoulli fragment loss per ~ U[0, 0.6] per CAV
# feature, a quarter of them intact): the paper's repair trained on what the graph delivers.
base: cpu_v2vam_lcrn.yaml
name: cpu_v2vam_lcrn_packet
description: "The paper's V2VAM+LCRN fine-tuned on the packet channel (fragment loss)"
channel: {train_mode: packet, train_per_max: 0.6, mtu: 1200, train_ideal_share: 0.25}
train: {epochs: 3, lr: 0.0005, lr_step_epochs: 2, init_from: v2vlc_core/checkpoints/cpu_v2vam_lcrn__lossy.pt}
