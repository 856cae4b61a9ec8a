"""Setup script of the fivebar_dynamics package (ament_python)."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'fivebar_dynamics'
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
    ] + share_files('config', '*.yaml'),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fivebar developers',
    maintainer_email='fivebar@example.com',
    description='Rigid-body dynamics and forward simulation of the five-bar (no rclpy).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
)
