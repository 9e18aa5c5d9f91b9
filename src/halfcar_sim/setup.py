"""Build script of the ``halfcar_sim`` ROS 2 package (ament_python)."""

from setuptools import find_packages, setup

package_name = 'halfcar_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         ['config/simulator.yaml', 'config/fastdds_localhost.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='halfcar developers',
    maintainer_email='dev@halfcar.invalid',
    description='ROS 2 simulator node: publishes sensor_msgs/Imu and ground truth for the half-car model driving over a road.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'simulator = halfcar_sim.simulator_node:main',
        ],
    },
)
