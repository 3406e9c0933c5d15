"""Core geometry: rotations (wxyz quaternions), OpenCV pinhole cameras and oriented boxes.

Pure numpy functions over float64 arrays; shapes and frames are in each docstring.
"""

from wildlift.geometry.boxes import FACE_AXES as FACE_AXES
from wildlift.geometry.boxes import FACES as FACES
from wildlift.geometry.boxes import OrientedBoxes as OrientedBoxes
from wildlift.geometry.cameras import intrinsics as intrinsics
from wildlift.geometry.cameras import invert_pose as invert_pose
from wildlift.geometry.cameras import pixel_rays as pixel_rays
from wildlift.geometry.cameras import project as project
from wildlift.geometry.cameras import transform_points as transform_points
from wildlift.geometry.cameras import unproject as unproject
from wildlift.geometry.checks import as_array as as_array
from wildlift.geometry.gravity import cam2enu_rotation as cam2enu_rotation
from wildlift.geometry.gravity import ground_normal_cam as ground_normal_cam
from wildlift.geometry.gravity import up_world as up_world
from wildlift.geometry.rotations import axis_angle_to_matrix as axis_angle_to_matrix
from wildlift.geometry.rotations import is_rotation as is_rotation
from wildlift.geometry.rotations import matrix_to_quat as matrix_to_quat
from wildlift.geometry.rotations import quat_conjugate as quat_conjugate
from wildlift.geometry.rotations import quat_multiply as quat_multiply
from wildlift.geometry.rotations import quat_normalize as quat_normalize
from wildlift.geometry.rotations import quat_to_matrix as quat_to_matrix
from wildlift.geometry.rotations import slerp as slerp
from wildlift.geometry.rotations import wxyz_to_xyzw as wxyz_to_xyzw
from wildlift.geometry.rotations import xyzw_to_wxyz as xyzw_to_wxyz
