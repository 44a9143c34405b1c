"""ament_python package offemma_planner (colcon on Jazzy, pip in a venv)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'offemma_planner'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='OFF-EMMA developers',
    maintainer_email='offemma@example.org',
    description='OFF-EMMA planner: VLM planning with COT-SC, graph launcher, replay.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'planner_node = offemma_planner.node.planner_node:main',
            'offemma-graph = offemma_planner.launcher.graph:main',
            'offemma-replay = offemma_planner.replay.cli:main',
            'offemma-make-bag = offemma_planner.evaluation.make_bag:main',
            'offemma-scenario = offemma_planner.scenario.cli:main',
        ],
    },
)
