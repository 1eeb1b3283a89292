"""Photo(s) + mesh -> scene bundle: markers (ArUco / ChArUco, MARKERS.yaml) or clicked points,
camera pose and intrinsics (solvePnP + RANSAC + Levenberg-Marquardt), the report and overlay,
EXIF focal lengths, and HDR merging of exposure brackets (Debevec).

Modules: :mod:`.inputs` (MARKERS/POINTS/INTRINSICS files), :mod:`.markers` (detection),
:mod:`.pose` (calibration), :mod:`.edges` (the mesh's visible edges; the camera refined on
them against the photo's, ``--refine edges``), :mod:`.report` (JSON report, overlay), :mod:`.bundle`
(``relightjax calibrate``), :mod:`.hdr` (``relightjax hdr``), :mod:`.cli` (argument parsing).
"""

from .bundle import CalibrationResult, calibrate_photo, read_photo_u8, write_outputs
from .edges import EdgeRefinement, refine_on_edges, visible_edge_samples
from .hdr import exposure_time, merge_debevec, read_brackets
from .inputs import Intrinsics, load_intrinsics, load_markers, load_points
from .markers import Detections, detect
from .pose import Pose, exif_intrinsics, focal_mm_intrinsics, opencv_pose, solve_pose
from .report import feature_edges, overlay, vertex_reprojection_rms

__all__ = ["CalibrationResult", "calibrate_photo", "read_photo_u8", "write_outputs", "EdgeRefinement",
           "refine_on_edges", "visible_edge_samples", "exposure_time",
           "merge_debevec", "read_brackets", "Intrinsics", "load_intrinsics", "load_markers", "load_points",
           "Detections", "detect", "Pose", "exif_intrinsics", "focal_mm_intrinsics", "opencv_pose", "solve_pose",
           "feature_edges", "overlay", "vertex_reprojection_rms"]
