"""ament_python package offemma_segment (colcon on Jazzy, pip in a venv)."""


from setuptools import find_packages, setup

PACKAGE = 'offemma_segment'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='OFF-EMMA developers',
    maintainer_email='offemma@example.org',
    description='OFF-EMMA VP-Block: two-stage segmentation as a visual prompt.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'segment_node = offemma_segment.segment_node:main',
            'offemma-segment = offemma_segment.cli:main',
            'offemma-train-segformer = offemma_segment.train:main'
        ],
    },
)
