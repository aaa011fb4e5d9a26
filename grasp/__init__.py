"""edgegrasp.grasp: per-shape grasp points, depth, camera and robot geometry, pick order.

Geometry on arrays and boxes (numpy + OpenCV); never imports torch,
model_zoo, export or runtime. Small ONNX networks run in onnxruntime,
opened on first use (`edgegrasp.grasp.crop_net`): the centroid of irregular
dishes (`centroid_net`), the correction of irregular and square dishes'
detector boxes (`box_refiner`) and the grasp point of chopstick pairs from a
strip along them (`stick_net`).

Public API
----------
extract_grasp(image, box_xyxy, shape, depth=None, camera=None, cam_to_robot=None, params=None,
              class_name=None) -> Grasp
extract_grasps(image, detections, shapes, depth=None, camera=None, cam_to_robot=None, params=None) -> list[Grasp]
    The paper's Algorithm 1 per shape type (see `edgegrasp.grasp.shapes`).
    class_name (extract_grasps: each detection's) is the detector's class,
    which a box refiner with a class input and the stick network use.
    Never raise on bad data: a failed grasp is `Grasp.failed(shape, reason)`;
    a box touching the image border fails with "cut off by the image border"
    (`GraspParams.reject_cut_off`, `border_margin_px`). `ok` is about the 2-D
    grasp; depth problems leave it ok and are noted in `reason`.
extract_grasp_geometry / extract_grasps_geometry
    The same, also returning `GraspGeometry` (dish centre and extents) for
    `plan_picks`.
GraspParams
    Every OpenCV tuning parameter, with documented defaults.
CameraIntrinsics(fx, fy, cx, cy, width, height, depth_scale=0.001)
    .from_json(path), .from_dict(d), .deproject(u, v, z) -> (X, Y, Z).
transform_from_xz_rotations(rx_deg, rz_deg, t) -> 4x4 camera-to-robot matrix
    (p_robot = Rz(rz) Rx(rx) p_camera + t).
depth_at(depth, u, v, depth_scale=0.001, params=None) -> (metres | None, note)
    Robust median at a pixel. top_surface_depth(depth, region, ...) -> the nearest
    surface (a dish top) in a region: what extract_grasp uses by default.
plan_picks(detections, grasps, gripper=GripperSpec(), drop_point_uv=None, ...) -> PickPlan
    Which dishes the gripper can reach without touching a neighbour, in
    pick order, simulating removal.
"""

from edgegrasp.grasp.camera import (
    CameraIntrinsics,
    as_transform,
    camera_to_robot,
    rotation_x,
    rotation_z,
    transform_from_xz_rotations,
)
from edgegrasp.grasp.depth import depth_at, depth_to_metres, top_surface_depth
from edgegrasp.grasp.extract import (
    CUT_OFF_REASON,
    GraspGeometry,
    extract_grasp,
    extract_grasp_geometry,
    extract_grasps,
    extract_grasps_geometry,
    warm_up,
)
from edgegrasp.grasp.params import GraspParams
from edgegrasp.grasp.pick_order import GripperSpec, PickPlan, PickStep, plan_picks

__all__ = [
    "CUT_OFF_REASON",
    "CameraIntrinsics",
    "GraspGeometry",
    "GraspParams",
    "GripperSpec",
    "PickPlan",
    "PickStep",
    "as_transform",
    "camera_to_robot",
    "depth_at",
    "depth_to_metres",
    "extract_grasp",
    "extract_grasp_geometry",
    "extract_grasps",
    "extract_grasps_geometry",
    "plan_picks",
    "rotation_x",
    "rotation_z",
    "top_surface_depth",
    "transform_from_xz_rotations",
    "warm_up",
]
