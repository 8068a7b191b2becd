# The demo scene with its vehicles as hosts over an emulated radio (run as root): each vehicle in
# its own network namespace, 12 Mbit/s per sender (tbf) and 10 % datagram loss (nftables) applied
# by the kernel, features and the ego's pose as best-effort UDP datagrams (docs/NETWORK.md). The
# replays run at half the recorded rate, 5 Hz: pacing cannot cross hosts, and at 10 Hz the three
# vehicles' processes need more than this 2-core machine's two cores, so the ego node falls behind
# by up to its queue depth (~1 s; docs/NETWORK.md, "Where the time goes"). sparse+int8 features
# (25.7 kB: int8's values, AP within 0.001 of raw, without its zeros: v2vlc bench codecs) take 18 ms
# of air, int8's 36.9 kB 25 ms, fp16's 51 ms. The ego fuses what arrived 0.2 s after its own scan.
#   v2vlc up scenarios/radio_12mbit_10pct.yaml --json run.json
name: radio_12mbit_10pct
scene: ../out/demo/test/2021_08_16_08_06_28   # written by bench/demo.sh (seed 7)
checkpoint: ../v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
codec: sparse+int8
channel: {mode: packet, per: 0.1, bandwidth_mbps: 12.0}
deadline_s: 0.2
strict: false
rate: 0.5
netns: true
offline_control: true   # the same frames offline with the packet channel, AP side by side
domains: auto
zenoh_port: auto
