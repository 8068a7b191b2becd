"""The scenario graph behind `v2vlc up`, without ROS: the plan (vehicles, domains, typed node
parameters: :mod:`.plan`, :mod:`.params`), the process group (start, readiness, stop:
:mod:`.processes`), the results (ground truth, AP, latency, summary: :mod:`.results`) and the
supervisor that runs them (:mod:`.supervisor`, ``python -m v2vlc_core.graph.supervisor``)."""
