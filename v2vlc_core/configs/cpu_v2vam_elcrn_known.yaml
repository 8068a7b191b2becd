# Ours with the erasure-aware repair (issue 13): the default's design (V2VAM + element-aware LCRN)
# told the receiver's KNOWN erasures - the packet channel's missing ranges, decoded to elements -
# so a lost element is lost for sure (kept = 0) instead of being guessed from its value (a lost
# element is an exact 0, as are half of the clean feature's). Fine-tuned from the Lossy default
# on the packet channel offline exactly as cpu_v2vam_elcrn_packet (its control without the mask):
# raw float32 features in 1200-byte fragments, per ~ U[0, 0.6] per CAV feature, a quarter intact.
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_known
description: "Ours with known erasures, fine-tuned on the packet channel"
lcrn: {enabled: true, uncertainty: true, design: element, known_erasures: true}
channel: {train_mode: packet, train_per_max: 0.6, mtu: 1200, train_ideal_share: 0.25}
train: {epochs: 3, lr: 0.0005, lr_step_epochs: 2, init_from: v2vlc_core/checkpoints/cpu_v2vam_elcrn__lossy.pt}
