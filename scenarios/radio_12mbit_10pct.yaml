# The demo scene with its vehicles as hosts over an emulated radio (run as root): each vehicle in
# its own network namespace, 12 Mbit/s per sender (tbf) and 10 % datagram loss (nftables) applied
# by the kernel, features as best-effort UDP datagrams (docs/NETWORK.md). The replays run at the
# recorded 10 Hz (pacing cannot cross hosts); the ego fuses what arrived 0.2 s after its own scan.
#   v2vlc up scenarios/radio_12mbit_10pct.yaml --json run.json
name: radio_12mbit_10pct
scene: ../out/demo/test/2021_08_16_08_06_28   # written by bench/demo.sh (seed 7)
checkpoint: ../v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
codec: fp16
channel: {mode: packet, per: 0.1, bandwidth_mbps: 12.0}
deadline_s: 0.2
strict: false
rate: 1.0
netns: true
domains: auto
zenoh_port: auto
