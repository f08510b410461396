"""ament_python package flexgantry_ros.

Executables are installed as data files into ``lib/flexgantry_ros/`` (where ``ros2 run`` looks), both by
``colcon build`` and by ``pip install``: pip ignores ``setup.cfg``'s ``install_scripts``, so console scripts
would land in ``bin/`` instead.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "flexgantry_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    # PEP 561: the package's type hints are for its users' type checkers too.
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml", "LICENSE"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        # ros2 launch flexgantry_ros testbench.launch.py looks in share/<package>/launch.
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"lib/{PACKAGE}", sorted(glob("resource/lib/*"))),
    ],
    # numpy 2.4 and scipy 1.17 need Python 3.11.
    python_requires=">=3.11",
    # The minor versions the test suite runs against (numpy 2.4, scipy 1.17, rosbags 0.11, PyYAML 6.0, matplotlib 3.11,
    # ruamel.yaml 0.19; matplotlib draws the Section 5.2 figure).
    install_requires=[
        "numpy>=2.4,<2.5",
        "scipy>=1.17,<1.18",
        "rosbags>=0.11,<0.12",
        "PyYAML>=6.0,<7",
        "matplotlib>=3.10,<3.12",
        # Bags' metadata.yaml (core/io/bags.py), as rosbags reads and writes it.
        "ruamel.yaml>=0.18,<0.20",
    ],
    extras_require={
        # ROS 2 Jazzy from PyPI for machines without a ROS install; a Jazzy machine has these already.
        "ros": ["ros-jazzy-rclpy[fastrtps]==7.1.6", "ros-jazzy-common-interfaces==5.3.6"],
        # The twincat_bridge node's ADS client (its wheel ships Beckhoff's ADS library and an ADS test server).
        "twincat": ["pyads>=3.6,<3.7"],
        "test": ["pytest>=8,<10", "pytest-timeout>=2.4,<2.5", "colcon-core>=0.18,<0.22", "colcon-ros>=0.5,<0.6",
                 "ruff>=0.17,<0.18", "mypy>=1.20,<1.21", "mcap>=1.6,<1.7", "mcap-ros2-support>=0.6,<0.7",
                 "pyads>=3.6,<3.7"],
    },
    # A typed package (py.typed) is installed unzipped, so that type checkers can read it (PEP 561).
    zip_safe=False,
    maintainer="flexgantry_ros developers",
    maintainer_email="flexgantry-ros@users.noreply.github.com",
    description="Emulated gantry testbench with compliant joints and its pivot-distance calibration (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={"console_scripts": ["flexgantry-experiment = flexgantry_ros.cli.experiment:main"]},
)
