"""Setup script of the fivebar_description package (ament_python)."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'fivebar_description'
here = os.path.dirname(os.path.abspath(__file__))


def share_files(subdir, pattern):
    """Return a data_files entry installing subdir/pattern into share/<pkg>/subdir, or none."""
    files = sorted(os.path.relpath(path, here)
                   for path in glob(os.path.join(here, subdir, pattern)))
    return [(os.path.join('share', package_name, subdir), files)] if files else []


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ] + share_files('urdf', '*.urdf') + share_files('launch', '*.py')
      + share_files('rviz', '*.rviz') + share_files('config', '*.yaml'),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fivebar developers',
    maintainer_email='fivebar@example.com',
    description='The five-bar as URDF, its four joint angles for robot_state_publisher and '
                'RViz markers of the controller and the haptic scene.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'linkage_node = fivebar_description.linkage_node:main',
        ],
    },
)
