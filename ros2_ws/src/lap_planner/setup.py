"""ament_python package lap_planner (also pip-installable)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "lap_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/tracks", glob("tracks/*.yaml")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "cvxpy", "clarabel",
                      "matplotlib", "mcap", "mcap-ros2-support"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    description="Thermal-aware minimum-lap-time strategy planner for electric race cars",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "lap-planner = lap_planner.cli:main",
            "planner = lap_planner.ros.planner:main",
            "simulator = lap_planner.ros.simulator:main",
            "recorder = lap_planner.ros.recorder:main",
            "replayer = lap_planner.ros.replayer:main",
        ],
    },
)
