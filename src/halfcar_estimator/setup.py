"""Build script of the ``halfcar_estimator`` ROS 2 package (ament_python)."""

from setuptools import find_packages, setup

package_name = 'halfcar_estimator'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         ['config/estimator.yaml', 'config/residual_monitor.yaml']),
        ('share/' + package_name + '/launch',
         ['launch/sim_estimate.launch.py', 'launch/replay_estimate.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='halfcar developers',
    maintainer_email='dev@halfcar.invalid',
    description='ROS 2 estimator node: fuses an IMU stream into body pitch and vertical acceleration.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'estimator = halfcar_estimator.estimator_node:main',
            'residual_monitor = halfcar_estimator.residual_monitor_node:main',
        ],
    },
)
