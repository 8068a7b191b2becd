"""ament_python package v2vlc_ros: ROS 2 node executables (installed where `ros2 run` looks)."""

from setuptools import find_packages, setup

PACKAGE = "v2vlc_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        # the ament index marker makes `ros2 run` / ament_index find the package
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # Fast DDS profile (SHM segment, heartbeat); rosenv points FASTRTPS_DEFAULT_PROFILES_FILE here
        (f"share/{PACKAGE}/config", ["config/fastdds_profiles.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="v2vlc maintainers",
    maintainer_email="maintainers@v2vlc.example.org",
    description="ROS 2 nodes for V2V cooperative perception under lossy communication",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # one line per node executable: "<exe> = v2vlc_ros.<module>:main"
            "feature_probe = v2vlc_ros.feature_probe:main",
            "v2v_link = v2vlc_ros.zenoh_link:main",
            "bag_replay = v2vlc_ros.bag_replay:main",
            "topic_tool = v2vlc_ros.topic_tool:main",
            "cav_node = v2vlc_ros.cav_node:main",
            "ego_node = v2vlc_ros.ego_node:main",
            "recorder = v2vlc_ros.recorder:main",
            "live_view = v2vlc_ros.live_view:main",
        ],
    },
)
