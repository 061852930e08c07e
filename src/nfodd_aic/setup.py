from setuptools import setup

package_name = "nfodd_aic"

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
    description="NLMS adaptive filters, training signals, adaptive modeler and inverse "
                "controller for nfodd.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "adaptive_modeler = nfodd_aic.adaptive_modeler_node:main",
            "inverse_controller = nfodd_aic.inverse_controller_node:main",
        ],
    },
)
