"""ament_python packaging for ltmap_ros."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'ltmap_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='ltmap_ros maintainers',
    maintainer_email='ltmap@example.com',
    description='Landmark-Tree Map teach-and-repeat navigation for omnidirectional cameras',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'ltmap = ltmap_ros.cli:main',
            'teach = ltmap_ros.ros.teach_node:main',
            'repeat = ltmap_ros.ros.repeat_node:main',
            'simulate = ltmap_ros.ros.simulate_node:main',
            'replay = ltmap_ros.ros.replay_node:main',
        ],
    },
)
