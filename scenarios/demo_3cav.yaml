# 3-vehicle demo: the twin test scene from `make demo` (bench/demo.sh), the runtime's default
# checkpoint (V2VAM+LCRN at the CPU real-time scale; the study-scale model is cpu_v2vam_lcrn__lossy.pt).
# Override the channel on the command line, e.g. --channel lossy:p=-1 or --channel packet:per=0.2
name: demo_3cav
scene: ../out/demo/test/2021_08_16_08_06_28   # written by bench/demo.sh (seed 7)
checkpoint: ../v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
codec: fp16
channel: {mode: ideal}
deadline_s: 0.2   # the ego fuses what arrived 0.2 s after its own scan and answers every scan
strict: false      # strict (wait for every CAV) would wait give_up_s for a feature lost whole
give_up_s: 20.0
rate: 0.0          # as fast as the ego produces results (paced on its detections)
domains: auto
zenoh_port: auto
