"""Digital twin: procedural towns, traffic, CAVs and a spinning-LiDAR ray caster that write OPV2V scenes.

Public entry::

    from v2vlc_core.twin import generate_split, LidarConfig
    summary = generate_split(out_dir, split, n_scenes, n_frames, seed,
                             n_cavs=(2, 5),            # int, or inclusive (min, max) drawn per scene
                             lidar=LidarConfig(),      # 32 beams, +2..-25 deg, 0.2 deg azimuth, 120 m
                             town_style=None,          # None: "grid" for train/validate/test,
                                                       #       "suburb" for test_heldout
                             binary_pcd=False,         # Open3D-style ascii PCD by default
                             progress=None)            # optional callable(i, n_scenes, name)

writes ``<out_dir>/<split>/<YYYY_MM_DD_HH_MM_SS>/data_protocol.yaml`` and ``<cav_id>/<%06d>.pcd|.yaml``
through ``v2vlc_core.scenes.opv2v.write_cav_frame`` and returns a summary (scenarios, frames, cav_frames,
boxes, points_per_scan, seconds, cav_frames_per_s, cooperation_share). Same arguments -> identical files.

LiDAR (``LidarConfig`` defaults): 32 beams evenly spaced from -25 to +2 deg (CARLA's lower/upper_fov as
OPV2V used them), 0.2 deg azimuth steps (1800 columns, 57 600 rays per rotation, ~50-55 k returns in a
town), 120 m range, Gaussian range noise 2 cm, 5 % random dropout, intensity = material reflectivity x
exp(-0.004 r) (CARLA's attenuation model; road 0.3, buildings 0.45-0.75, walls 0.35-0.6, trees 0.15-0.3,
vehicle paint 0.55-0.95) in [0, 1]. One rotation per saved frame (no motion distortion). All configurable.

Towns (``STYLES``): ``grid`` (style A: 38-65 m blocks, one lane per direction + curb parking, tall
buildings at the sidewalk, dense traffic with traffic lights) and ``suburb`` (style B, the held-out
"Culver City" role: 85-130 m blocks, two lanes per direction, low set-back houses, garden walls, trees,
sparser parking). Every scene draws its own numbers inside the style's ranges. Vehicles: cars
4.2-4.9 x 1.8-2.0 x 1.4-1.6, SUVs 4.6-5.0 x 1.9-2.0 x 1.7-1.85, vans 5.0-5.5 x 2.0-2.2 x 2.0-2.4, trucks
7.5-10 x 2.4-2.55 x 3.0-3.5, buses 11-12 x 2.5 x 3.1-3.3; CAVs are cars. 2-5 CAVs start around one
intersection, each on its own approach and within 60 m of the ego (the ego, the smallest id since CAV
ids ascend in spawn order, approaching it 18-45 m back, the second on a cross street 4-24 m from it,
others on the other cross street, oncoming or just past it; ``generate.CAV_SLOTS``), all drive lane-following routes with random turns at 10 Hz,
stop at red lights and never overlap another vehicle.

Conventions and choices:
- CARLA frame (x forward, y right, z up), poses ``[x, y, z, roll, yaw, pitch]`` in degrees; flat ground at
  z = 0, so roll = pitch = 0. The LiDAR sits at x=-0.5, z=1.9 on the car; points are in the sensor frame.
- Timestamps start at a seeded even CARLA-like frame id and advance by 2 per 0.1 s; CAV and vehicle ids are
  distinct 4-digit ints. Scenario names are seeded date-times.
- The CAV's own body is left out of its own scan (no own-car points); readers that crop
  x in [-1.95, 2.95], y in [-1.1, 1.1] lose nothing.
- Labels (OPV2V rule): a vehicle is listed for a CAV iff at least one of that CAV's returned points hit it
  (all returns are within the 120 m range); the CAV itself is excluded, other CAVs and parked vehicles are
  included. Every labelled vehicle has >= 1 point strictly inside its box, unlabelled ones have none.
- Vehicle entries: ``location`` on the ground (z = 0), ``center`` (0, 0, h/2), ``extent`` HALF sizes,
  ``angle`` [0, yaw, 0] degrees, ``speed`` km/h. ``ego_speed`` km/h, ``plan_trajectory`` 5 points
  [x, y, km/h] 0.5 s apart, ``predicted_ego_pos`` = true pose + GPS noise (0.2 m, 0.2 deg). No cameras.
- ``cooperation_share(split_dir)`` reads the yaml files of a split and returns, for the paper range
  (x +-140, y +-40) and the CPU range (x +-48, y +-24), the share of ground-truth vehicles the ego does not
  see but a CAV within 70 m does.
"""

from v2vlc_core.twin.generate import (
    DEFAULT_STYLE,
    EVAL_RANGES,
    SPLITS,
    cooperation_share,
    cooperation_share_from_frames,
    generate_scenario,
    generate_split,
)
from v2vlc_core.twin.lidar import BoxSet, LidarConfig, cast_raw, scan
from v2vlc_core.twin.town import STYLES, TownStyle, build_town

__all__ = ["generate_split", "generate_scenario", "cooperation_share", "cooperation_share_from_frames",
           "LidarConfig", "BoxSet", "cast_raw", "scan", "STYLES", "TownStyle", "build_town", "SPLITS",
           "DEFAULT_STYLE", "EVAL_RANGES"]
