from setuptools import setup

package_name = "nfodd_plant_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="nfodd maintainers",
    maintainer_email="maintainers@nfodd-project.org",
    description="NFODD plant physics: pickup head, compensator, PZT hysteresis, disk, "
                "air bearing.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "plant_sim = nfodd_plant_sim.plant_sim_node:main",
        ],
    },
)
