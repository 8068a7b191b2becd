# Ours under packet loss (issue 13, the erasure-aware repair): the default's design (V2VAM +
# element-aware LCRN, whose repair already takes the channel's mask as its target and the
# received zeros as a cue), fine-tuned from the Lossy default on the link's packet channel
# offline (channel.offline.packet_loss: raw float32 features in 1200-byte fragments, Bernoulli
# fragment loss per ~ U[0, 0.6] per CAV feature, a quarter of them intact; a lost fragment zeroes
# its strip of one channel, a lost header loses the feature). Compared with the default (trained
# on Lossy) and its ego-only control on the same packet channel.
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_packet
description: "Ours fine-tuned on the packet channel (fragment loss)"
channel: {train_mode: packet, train_per_max: 0.6, mtu: 1200, train_ideal_share: 0.25}
train: {epochs: 3, lr: 0.0005, lr_step_epochs: 2, init_from: v2vlc_core/checkpoints/cpu_v2vam_elcrn__lossy.pt}
