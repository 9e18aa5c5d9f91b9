"""Build script of the ``halfcar_optimizer`` ROS 2 package (ament_python)."""

from setuptools import find_packages, setup

package_name = 'halfcar_optimizer'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/optimizer.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='halfcar developers',
    maintainer_email='dev@halfcar.invalid',
    description='ROS 2 optimiser node: runs the DOE and response-surface optimisation as a service and publishes recommended coefficients.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'optimizer = halfcar_optimizer.optimizer_node:main',
        ],
    },
)
