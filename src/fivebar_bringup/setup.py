"""Setup script of the fivebar_bringup package (ament_python)."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'fivebar_bringup'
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
    ] + share_files('launch', '*.py') + share_files('config', '*.yaml'),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fivebar developers',
    maintainer_email='fivebar@example.com',
    description='Five-bar launch files, parameter files, session recorder and analysis.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'record_session = fivebar_bringup.record_session:main',
            'analyze_session = fivebar_bringup.analyze_session:main',
            'commission = fivebar_bringup.commission:main',
            'excite = fivebar_bringup.excite:main',
            'identify = fivebar_bringup.identify:main',
            'tune = fivebar_bringup.tune:main',
        ],
    },
)
