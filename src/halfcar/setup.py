from setuptools import find_packages, setup

package_name = 'halfcar'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='halfcar developers',
    maintainer_email='dev@halfcar.invalid',
    description='Pure-Python core of halfcar (no rclpy): half-car model, roads, exact solver, IMU synthesis, effects, estimation, DOE and model-vs-measurement analysis; the `halfcar` command.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'halfcar = halfcar.cli:main',
        ],
    },
)
