"""OPV2V scene folders: reader and writer.

Layout: `<split>/<scenario>/data_protocol.yaml` and one folder per CAV id (numeric; negative ids
are road-side units), holding `<ts>.pcd` + `<ts>.yaml` per timestamp (`ts` a 6-digit CARLA frame
id). The sorted yaml names are the timeline; yaml files whose name contains `additional` are not
frames. Every inconsistency raises `SceneFormatError` naming the file or folder; nothing is
skipped silently.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..errors import SceneFormatError
from .pcd import read_pcd, write_pcd

_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@dataclass
class VehicleLabel:
    """One labelled vehicle of a CAV's yaml (world frame, CARLA convention).

    `location` actor origin, `center` box offset added in world axes (not rotated), `extent`
    HALF sizes, `angle` `[roll, yaw, pitch]` degrees, `speed` km/h.
    """

    location: np.ndarray
    center: np.ndarray
    extent: np.ndarray
    angle: np.ndarray
    speed: float = 0.0


@dataclass
class CavFrame:
    """One CAV at one timestamp: its LiDAR pose, raw sensor-frame points and labels."""

    cav_id: int
    timestamp: str
    lidar_pose: np.ndarray
    points: np.ndarray
    vehicles: dict = field(default_factory=dict)
    yaml: dict = field(default_factory=dict)

    @property
    def true_ego_pos(self) -> np.ndarray:
        """The vehicle's own pose `(6,)` (the yaml's `true_ego_pos`, same convention as
        `lidar_pose`); the LiDAR pose when the yaml has none, or a malformed one."""
        value = self.yaml.get("true_ego_pos")
        try:
            pose = np.array(value, dtype=np.float64).reshape(6)
        except (TypeError, ValueError):
            return np.asarray(self.lidar_pose, dtype=np.float64)
        return pose if np.isfinite(pose).all() else np.asarray(self.lidar_pose, dtype=np.float64)


def format_timestamp(ts) -> str:
    """`69` or `"000069"` -> `"000069"` (CARLA frame ids are written `%06d`)."""
    if isinstance(ts, (int, np.integer)):
        if ts < 0:
            raise SceneFormatError(f"timestamp {ts} is negative")
        return f"{int(ts):06d}"
    s = str(ts)
    if not s.isdigit():
        raise SceneFormatError(f"timestamp {ts!r} is not a frame number")
    return s


def _cav_sort_key(cav_id: int):
    # Vehicles ascending first, road-side units (negative ids) last.
    return (cav_id < 0, abs(cav_id))


def _is_cav_dir(p: Path) -> bool:
    name = p.name[1:] if p.name.startswith("-") else p.name
    return p.is_dir() and name.isdigit()


def _vec(value, n, what, path):
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SceneFormatError(f"{path}: {what} is not a list of numbers") from None
    if arr.shape != (n,):
        raise SceneFormatError(f"{path}: {what} must hold {n} numbers, got {arr.size}")
    return arr


def parse_vehicles(raw, path) -> dict:
    """The yaml `vehicles` mapping -> `{id: VehicleLabel}` (ids as ints)."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise SceneFormatError(f"{path}: 'vehicles' is not a mapping")
    out = {}
    for vid, v in raw.items():
        try:
            key = int(vid)
        except (TypeError, ValueError):
            raise SceneFormatError(f"{path}: vehicle id {vid!r} is not an integer") from None
        if not isinstance(v, dict):
            raise SceneFormatError(f"{path}: vehicles.{vid} is not a mapping")
        for k in ("location", "center", "extent", "angle"):
            if k not in v:
                raise SceneFormatError(f"{path}: vehicles.{vid} has no '{k}'")
        out[key] = VehicleLabel(
            location=_vec(v["location"], 3, f"vehicles.{vid}.location", path),
            center=_vec(v["center"], 3, f"vehicles.{vid}.center", path),
            extent=_vec(v["extent"], 3, f"vehicles.{vid}.extent", path),
            angle=_vec(v["angle"], 3, f"vehicles.{vid}.angle", path),
            speed=float(v.get("speed", 0.0) or 0.0))
    return out


def read_yaml(path) -> dict:
    """Load a yaml mapping; unreadable or non-mapping files raise `SceneFormatError`."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = yaml.load(f, Loader=_Loader)
    except OSError as err:
        raise SceneFormatError(f"{path}: cannot read yaml ({err.strerror})") from None
    except yaml.YAMLError as err:
        raise SceneFormatError(f"{path}: corrupt yaml ({str(err).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise SceneFormatError(f"{path}: yaml is not a mapping")
    return data


class Scenario:
    """One OPV2V scenario folder.

    `.name`, `.path`, `.cav_ids` (ints; vehicles ascending, road-side units last; the first is
    the default ego), `.timestamps` (sorted strings, shared by all CAVs), `.protocol` (the
    data_protocol.yaml mapping, {} when absent), `.read(cav_id, ts) -> CavFrame`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.name = self.path.name
        if not self.path.is_dir():
            raise SceneFormatError(f"{self.path}: scenario folder does not exist")
        cav_dirs = [p for p in self.path.iterdir() if _is_cav_dir(p)]
        if not cav_dirs:
            raise SceneFormatError(f"{self.path}: no CAV folders (numeric names) in scenario")
        self.cav_ids = sorted((int(p.name) for p in cav_dirs), key=_cav_sort_key)
        stamps = {}
        for cav in self.cav_ids:
            d = self.path / str(cav)
            names = {p.name for p in d.iterdir()}
            ts = sorted(n[:-5] for n in names if n.endswith(".yaml") and "additional" not in n)
            if not ts:
                raise SceneFormatError(f"{d}: CAV folder holds no frame yaml files")
            for t in ts:
                if f"{t}.pcd" not in names:
                    raise SceneFormatError(f"{d / (t + '.pcd')}: missing point cloud for "
                                           f"{d / (t + '.yaml')}")
            stamps[cav] = ts
        ref_cav = self.cav_ids[0]
        self.timestamps = stamps[ref_cav]
        for cav in self.cav_ids[1:]:
            if stamps[cav] != self.timestamps:
                a, b = set(self.timestamps), set(stamps[cav])
                only_ref, only_cav = sorted(a - b), sorted(b - a)
                raise SceneFormatError(
                    f"{self.path / str(cav)}: timestamps differ from CAV {ref_cav}: "
                    f"only in {ref_cav}: {only_ref[:10]}, only in {cav}: {only_cav[:10]}")
        proto = self.path / "data_protocol.yaml"
        self.protocol = read_yaml(proto) if proto.exists() else {}

    def __repr__(self):
        return (f"Scenario({self.name!r}, cavs={self.cav_ids}, "
                f"frames={len(self.timestamps)})")

    def __len__(self):
        return len(self.timestamps)

    def _check(self, cav_id, ts) -> tuple[int, str]:
        cav_id = int(cav_id)
        if cav_id not in self.cav_ids:
            raise SceneFormatError(f"{self.path}: no CAV {cav_id} (have {self.cav_ids})")
        ts = format_timestamp(ts)
        if ts not in self.timestamps:
            raise SceneFormatError(f"{self.path}: no timestamp {ts}")
        return cav_id, ts

    def read_pose(self, cav_id, ts) -> np.ndarray:
        """LiDAR pose `(6,)` of one CAV frame (reads only the yaml)."""
        cav_id, ts = self._check(cav_id, ts)
        path = self.path / str(cav_id) / f"{ts}.yaml"
        meta = read_yaml(path)
        if "lidar_pose" not in meta:
            raise SceneFormatError(f"{path}: no 'lidar_pose'")
        return _vec(meta["lidar_pose"], 6, "lidar_pose", path)

    def read(self, cav_id, ts, points: bool = True) -> CavFrame:
        """One CAV frame: pose, raw sensor-frame points `(N, 4)` float32, labels, raw yaml."""
        cav_id, ts = self._check(cav_id, ts)
        ypath = self.path / str(cav_id) / f"{ts}.yaml"
        meta = read_yaml(ypath)
        if "lidar_pose" not in meta:
            raise SceneFormatError(f"{ypath}: no 'lidar_pose'")
        pose = _vec(meta["lidar_pose"], 6, "lidar_pose", ypath)
        vehicles = parse_vehicles(meta.get("vehicles"), ypath)
        pts = (read_pcd(self.path / str(cav_id) / f"{ts}.pcd") if points
               else np.zeros((0, 4), np.float32))
        return CavFrame(cav_id, ts, pose, pts, vehicles, meta)


def list_scenarios(split_dir) -> list:
    """All scenarios of a split folder, sorted by name (every sub-folder must be a scenario)."""
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        raise SceneFormatError(f"{split_dir}: split folder does not exist")
    subs = sorted(p for p in split_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not subs:
        raise SceneFormatError(f"{split_dir}: no scenario folders")
    return [Scenario(p) for p in subs]


def open_scenes(path) -> list:
    """A scenario folder -> [Scenario]; a split folder -> list_scenarios(path)."""
    path = Path(path)
    if path.is_dir() and any(_is_cav_dir(p) for p in path.iterdir()):
        return [Scenario(path)]
    return list_scenarios(path)


def _plain(obj):
    """numpy values -> plain Python for yaml.safe_dump."""
    if isinstance(obj, dict):
        return {(int(k) if isinstance(k, np.integer) else k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, VehicleLabel):
        return {"location": _plain(obj.location), "center": _plain(obj.center),
                "extent": _plain(obj.extent), "angle": _plain(obj.angle),
                "speed": float(obj.speed)}
    return obj


def write_yaml(path, data: dict) -> None:
    """Dump a mapping as yaml (leaf lists in flow style, floats exact via repr)."""
    with open(path, "w") as f:
        yaml.dump(_plain(data), f, Dumper=_Dumper, default_flow_style=None, sort_keys=False)


def write_cav_frame(scenario_dir, cav_id, ts, points, meta: dict, binary: bool = False):
    """Write `<scenario_dir>/<cav_id>/<ts>.pcd` and `.yaml`; returns (pcd_path, yaml_path).

    `ts` is an int or a 6-digit string; `meta` holds the yaml fields (`lidar_pose`, `vehicles`,
    ...; numpy values are converted). The PCD is Open3D-style ascii unless `binary`.
    """
    ts = format_timestamp(ts)
    if "lidar_pose" not in meta:
        raise SceneFormatError(f"write_cav_frame: meta for CAV {cav_id} at {ts} has no lidar_pose")
    d = Path(scenario_dir) / str(int(cav_id))
    d.mkdir(parents=True, exist_ok=True)
    pcd_path, yaml_path = d / f"{ts}.pcd", d / f"{ts}.yaml"
    write_pcd(pcd_path, points, binary=binary)
    write_yaml(yaml_path, meta)
    return pcd_path, yaml_path


def write_data_protocol(scenario_dir, info: dict):
    """Write `<scenario_dir>/data_protocol.yaml`; returns its path."""
    d = Path(scenario_dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / "data_protocol.yaml"
    write_yaml(path, info)
    return path
