"""Topic names of the graph in one place.

Outputs are relative names so that a node namespace applies to them; the inputs default to
the absolute RELLIS-3D names and are meant to be remapped or set by parameter.
"""

CAMERA_IMAGE = '/pylon_camera_node/image_raw'
CAMERA_INFO = '/pylon_camera_node/camera_info'
ODOMETRY = '/odometry/filtered'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

SEGMENTATION_MASK = 'offemma/segmentation/mask'
SEGMENTATION_OVERLAY = 'offemma/segmentation/overlay'
SEGMENTATION_LABELS = 'offemma/segmentation/labels'

PLANNER_PATH = 'offemma/planner/path'
PLANNER_CHAINS = 'offemma/planner/chains'
PLANNER_REASONING = 'offemma/planner/reasoning'

# The plan guard's traversability memory as a nav_msgs/OccupancyGrid, in the odometry frame.
GUARD_TRAVERSABILITY = 'offemma/guard/traversability'

# Which segmentation output the planner pairs with odometry, by the planner's
# `visual_prompt` parameter; "raw" is the camera image itself, "none" sends no image.
VISUAL_PROMPT_TOPICS = {
    'overlay': SEGMENTATION_OVERLAY,
    'mask': SEGMENTATION_MASK,
    'raw': CAMERA_IMAGE,
}

BASE_FRAME = 'base_link'


def compressed_topic(camera_topic: str) -> str:
    """image_transport's name of a camera's compressed stream: `<camera>/compressed`."""
    if camera_topic.endswith('/compressed'):
        return camera_topic
    return camera_topic.rstrip('/') + '/compressed'


def camera_info_topic(camera_topic: str) -> str:
    """The CameraInfo beside a camera image: `<camera namespace>/camera_info` (the image
    topic's parent, as image_transport and camera drivers name it)."""
    parent = camera_topic.rstrip('/').rsplit('/', 1)[0]
    return f'{parent}/camera_info' if parent else '/camera_info'
