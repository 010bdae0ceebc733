# Shared by the generality protocol's splits (plugins/dataset/SPLITS.md): DatasetConfig fields
# (plugins/dataset/synthetic/generate.py). The arms are those of the training families; the
# held-out families (kinova, abb_irb, unimation) appear in no file but unseen_family.yaml.
robots: [ur3, ur5, ur10, panda, xarm6, xarm7, unitree_z1, so100, kuka_iiwa, kuka_iiwa14, kuka_kr3, kuka_kr5_arc,
         kuka_kr6_r900, kuka_kr10, kuka_kr16, kuka_kr120, kuka_kr150, kuka_kr210, vx300s, wx250s, al5d]
distractors: [ur5, ur10, panda, xarm7, kuka_iiwa, kuka_kr6_r900, unitree_z1]
cell:
  rail_probability: 0.1
  ceiling_mount_probability: 0.08
  wall_mount_probability: 0.08
  pedestal_height_min_m: 0.2
  pedestal_height_max_m: 1.2
  floor_robot_area_factor: 4.0
scanner:
  angular_step_deg: 0.2
  visibility_samples: 10000
  view_screen_cover_min: 0.75    # the occluded tier's screens hide 75-92 % of a robot's surface area
  view_screen_cover_max: 0.92
scanner_variation:          # the training scanners; unseen_scanner.yaml's lie outside every range
  angular_step_deg: [0.1, 0.3]            # 7 mm - 2 cm spacing on a robot 4 m away
  range_noise_sigma_m: [0.001, 0.005]
  registration_sigma_m: [0.0, 0.003]
  registration_sigma_deg: [0.0, 0.05]
  mixed_pixel_probability: [0.1, 0.5]
  export_voxel_m: [0.0, 0.01]             # raw, or a 1 cm export as TLS software writes it
tiers:
  easy: {min_instances: 1, max_instances: 3, min_distractors: 0, max_distractors: 1, min_stations: 3, max_stations: 4,
         clutter_scale: 0.5, pedestal_probability: 0.3}
  medium: {min_instances: 3, max_instances: 6, min_distractors: 1, max_distractors: 2, min_stations: 2, max_stations: 3,
           clutter_scale: 1.0, pedestal_probability: 0.4}
  hard: {min_instances: 6, max_instances: 10, min_distractors: 2, max_distractors: 3, min_stations: 1, max_stations: 2,
         clutter_scale: 1.6, pedestal_probability: 0.5}
  # robots behind welding screens among dense clutter, one station: a few percent of each visible
  occluded: {min_instances: 2, max_instances: 5, min_distractors: 1, max_distractors: 2, min_stations: 1,
             max_stations: 1, clutter_scale: 1.6, pedestal_probability: 0.3, screens_per_robot: 1.0,
             view_screen_probability: 1.0}
tier_cycle: [easy, medium, hard]
