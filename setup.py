from glob import glob

from setuptools import find_packages, setup

package_name = "recog_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["recog_ros", "recog_ros.*", "msg_adapters", "msg_adapters.*"]),
    package_data={"recog_ros.model": ["packaged/*.pt", "packaged/*.md",
                                      "packaged/reference_th30_tf50/*"],
                  "recog_ros.data.synth.realism": ["real.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,  # the packaged checkpoint is read from the package folder
    maintainer="recog_ros maintainers",
    maintainer_email="maintainers@recog-ros.invalid",
    description="ReCoG trajectory prediction as a ROS 2 node, with INTERACTION-format data tools.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "predictor = recog_ros.ros.node:main",
            "recog = recog_ros.tools.cli:main",
        ],
    },
)
