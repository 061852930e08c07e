from glob import glob

from setuptools import setup

package_name = "nfodd_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name, package_name + ".bag", package_name + ".sweep"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/faults", glob("config/faults/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="nfodd maintainers",
    maintainer_email="maintainers@nfodd-project.org",
    description="CLI, scenarios, runners, recorder and bag analysis for nfodd.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "nfodd = nfodd_bringup.cli:main",
            "analyse = nfodd_bringup.analyse:main",
            "recorder = nfodd_bringup.recorder_node:main",
            "composed = nfodd_bringup.composed:main",
        ],
    },
)
