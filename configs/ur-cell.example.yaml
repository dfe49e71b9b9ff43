# A real cell: copy this file, edit every value marked EDIT, then run
#   handeye calibrate --config my-cell.yaml --dry-run     (checks, plans, moves nothing)
#   handeye calibrate --config my-cell.yaml               (the calibration)
# Units are in the key names; poses are T_a_b = pose of frame b in frame a
# (4x4, metres), frames as in ../shared/spec/dataset-format.md.
setup: eye_to_hand           # eye_to_hand: camera fixed, target on the flange | eye_in_hand

robot:
  driver: ur_rtde
  host: 192.168.0.10         # EDIT: the controller's IP (remote control mode on e-Series)
  model: ur5e                # ur3 ur5 ur10 ur3e ur5e ur10e ur16e ur20 ur30
  home_joints_rad: [-1.5707963, -1.7, 1.9, -0.2, 1.5707963, 0.0]   # EDIT: a pose where the camera sees the whole target
  speed_rad_s: 1.05          # moveJ joint speed before speed_scale
  accel_rad_s2: 1.4
  speed_scale: 0.3           # start slow on a new cell
  settle_s: 0.5              # wait after the arm is steady before reading the pose and grabbing
  timeout_s: 30.0            # longest single move or controller call
  absolute_accuracy_mm: 0.5  # EDIT: the arm's absolute accuracy in the calibration volume
  absolute_accuracy_deg: 0.05 #      (1 sigma); the data cannot see it, so it is added to the result's uncertainty
  pose_repeatability_mm: 0.03 # EDIT: the datasheet's pose repeatability (ISO 9283, "±" mm; UR5e 0.03,
                             #       see the datasheet); the robot prior is never made tighter than it
  payload_kg: null           # EDIT: what the flange carries (the target, or the camera for eye-in-hand);
  payload_cog_m: null        #       set for the run and the previous payload restored; null: left as is
                             # the controller's TCP is never changed: flange poses are computed from it
  watchdog_hz: 4.0           # the control script stops the arm 1/4 s after losing the service (0: off)

camera:
  driver: opencv             # opencv (UVC/V4L2 device or stream URL) | folder (dry runs from images)
  device: 0                  # EDIT: /dev/video index or a stream URL
  width: 1920
  height: 1200
  exposure: null             # driver units; null leaves auto exposure
  flush_frames: 3            # frames discarded before each grab so none is stale
  intrinsics_file: null      # a YAML with K and dist, or give them here:
  K: [[1650.0, 0.0, 960.0], [0.0, 1650.0, 600.0], [0.0, 0.0, 1.0]]   # EDIT
  dist: [0.0, 0.0, 0.0, 0.0, 0.0]                                      # EDIT (OpenCV order)
  distortion_model: plumb_bob

target:
  type: checkerboard         # checkerboard | charuco | apriltag
  squares_x: 9               # squares, not inner corners; one of x/y even, the other odd
  squares_y: 6
  square_size_m: 0.03        # EDIT: measure the print
  # charuco: marker_size_m: 0.022, dictionary: DICT_5X5_100
  # apriltag: family: 36h11, id: 10, size_m: 0.048

guess:                       # rough values (a few cm / deg) from a tape measure
  T_base_camera: [[-1.0, 0.0, 0.0, -0.1], [0.0, 0.17, -0.985, 1.15], [0.0, -0.985, -0.17, 0.55], [0.0, 0.0, 0.0, 1.0]]
  T_flange_target: [[1.0, 0.0, 0.0, -0.105], [0.0, -1.0, 0.0, 0.06], [0.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]

envelope:                    # everything the flange and the target may reach, base frame
  box_min_m: [-0.75, -0.2, 0.08]
  box_max_m: [0.5, 0.95, 0.95]
  keepout_planes:            # allowed side: normal · p >= offset_m
    - {name: table, normal: [0.0, 0.0, 1.0], offset_m: 0.08}
  camera_keepout_radius_m: 0.3
  joint_min_rad: [-3.6, -3.3, -2.9, -3.6, -3.3, -3.3]
  joint_max_rad: [0.5, 0.0, 2.9, 2.0, 3.3, 3.3]
  wrist3_home_window_rad: 3.14159   # |q6 - q6_home| limit against cable wrap

plan:
  n_poses: 15
  n_candidates: 2000         # sampled per batch; more batches while fewer than min_feasible are
  min_feasible: 500          # feasible, up to max_candidates sampled in all
  max_candidates: 10000
  distance_band_m: [0.45, 0.9]      # camera to target centre; keep it in focus
  tilt_band_deg: [15.0, 45.0]
  margin_px: 60.0                   # target corners this far inside the image border
  bootstrap_rotation_deg: 5.0
  # noise the planner weighs stations by (1 sigma; leave out for the planner's
  # defaults 0.2 px, 0.0115 deg, 0.2 mm): corner detection, and the arm's
  # random pose error per axis (repeatability, not absolute accuracy)
  pixel_noise_px: 0.2
  robot_rotation_noise_deg: 0.0115
  robot_translation_noise_mm: 0.2

solve:
  model_robot_noise: true
  # auto: how strongly the reported flange poses hold is chosen by held-out
  # views (with 12 stations or fewer only when the robot noise estimated from
  # the data is implausibly large, over 1 mm or 0.1 deg); estimated: the robot
  # noise estimated from the data is kept
  robot_prior: auto
  # auto: refine the camera intrinsics jointly only when the corners fit clearly
  # better with them free and held-out views are predicted better (a lens
  # calibration that is off); true: always; false: keep camera.K/dist as given
  refine_intrinsics: auto

acceptance:                  # a result outside these is reported NOT ACCEPTED (and not activated)
  max_rotation_deg_1sigma: 0.05
  max_translation_mm_1sigma: 1.0
  max_reprojection_rms_px: 1.0
  min_samples: 10

output:
  dir: /var/lib/handeye/runs

api:
  token: null                # set HANDEYE_TOKEN in the environment instead of writing it here
  db_path: /var/lib/handeye/handeye.sqlite
  auto_activate: true
  verify:
    n_poses: 4
    drift_threshold_mm: 1.0
    drift_threshold_deg: 0.1
    on_drift: flag           # flag | recalibrate
