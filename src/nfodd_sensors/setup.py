from setuptools import setup

package_name = "nfodd_sensors"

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
    description="Dual laser Doppler vibrometer and A/D card models for nfodd; node ldv_sensors.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "ldv_sensors = nfodd_sensors.ldv_sensors_node:main",
        ],
    },
)
