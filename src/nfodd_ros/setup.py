from setuptools import setup

package_name = "nfodd_ros"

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
    description="The rclpy glue of the nfodd nodes: node skeleton, QoS, parameters, "
                "diagnostics, intra-process bus and the main() runner.",
    license="Apache-2.0",
    tests_require=["pytest"],
)
