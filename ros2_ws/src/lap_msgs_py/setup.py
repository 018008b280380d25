"""ament_python package lap_msgs_py (also pip-installable)."""

from setuptools import find_packages, setup

PACKAGE = "lap_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    description="Topic names, QoS and message conversions of lap_planner",
    license="Apache-2.0",
)
