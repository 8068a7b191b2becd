"""v2vlc_core: the ROS-free learning core of V2V cooperative perception under lossy communication.

Implements Li et al., "Learning for Vehicle-to-Vehicle Cooperative Perception under Lossy
Communication" (IEEE T-IV 2023): PointPillars features shared between vehicles, the LC-aware
Repair Network (LCRN) and the V2V Attention Module (V2VAM). Nothing in this package imports ROS.
"""

__version__ = "0.1.0"
