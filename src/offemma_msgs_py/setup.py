"""ament_python package offemma_msgs_py (colcon on Jazzy, pip in a venv)."""

from glob import glob
from os.path import isfile

from setuptools import find_packages, setup

PACKAGE = 'offemma_msgs_py'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', [p for p in sorted(glob('../../config/*')) if isfile(p)]),
        (f'share/{PACKAGE}/config/prompts', sorted(glob('../../config/prompts/*'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='OFF-EMMA developers',
    maintainer_email='offemma@example.org',
    description='OFF-EMMA shared vocabulary: topics, QoS, conversions, legend.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)
