"""ament_python package cts_ros: executables go to lib/cts_ros (setup.cfg), data to share/cts_ros."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "cts_ros"

# Console scripts; each resolves as `ros2 run cts_ros <name>` (tested in test/cli/test_cli_and_package.py).
ENTRY_POINTS = [
    "cts_sim = cts_ros.cli.sim:main",
    "cts_bench = cts_ros.cli.bench:main",
    "controller = cts_ros.nodes.controller:main",
    "ideal_arm = cts_ros.nodes.ideal_arm:main",
    "obstacle_player = cts_ros.nodes.obstacle_player:main",
    "node_bench = cts_ros.cli.node_bench:main",
    "wam_driver = cts_ros.nodes.wam_driver:main",
    "fake_wam = cts_ros.nodes.fake_wam:main",
    "cts_demo = cts_ros.demo.main:main",
    "wam_bench = cts_ros.cli.wam_bench:main",
    "cts_eval = cts_ros.cli.eval:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/urdf", glob("urdf/*.urdf")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="cts_ros maintainers",
    maintainer_email="maintainers@cts-ros.org",
    description="CTS obstacle-avoiding redundancy resolution and a Barrett WAM CAN driver",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    # cts_eval's pink_barrier baseline; the same pins as requirements-eval.txt (tools/setup.sh --tests installs it)
    extras_require={"eval": ["pin-pink==4.4.0", "qpsolvers==4.13.0", "daqp==0.11.0"]},
    # python-can finds backends by this group: can.Bus(interface="sim", ...) is the simulated WAM (cts_ros.wam.bus)
    entry_points={"console_scripts": ENTRY_POINTS, "can.interface": ["sim = cts_ros.wam.bus:SimBus"]},
)
