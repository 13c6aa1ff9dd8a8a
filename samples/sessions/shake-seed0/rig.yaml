# The rig of the shipped samples: the default rig (formats/rigs/default.yaml) with its D435s in their
# 424x240 stream (fx = fy = 307.5 px: the 848x480 mode halved), so the samples stay small. Only the
# camera sizes and intrinsics differ; everything else is the default rig.
# The default TransDex rig, modelled on the paper's robot (Sec. IV-A): a 7-DoF arm (here the KUKA
# LBR iiwa from pybullet_data), our generated 16-DoF five-finger hand with PaXini-like tactile arrays
# (fingertip 12x6, finger pad 10x6), a RealSense D435 at the wrist and one at the table, a Manus glove
# and an OptiTrack wrist rigid body. Every field, frame and unit: docs/rig.md. Schema: schemas/rig.schema.json.
format_version: 1
name: transdex-samples

arm:
  urdf: "pybullet_data:kuka_iiwa/model.urdf"
  base_link: lbr_iiwa_link_0
  tip_link: lbr_iiwa_link_7

hand:
  urdf: generated
  root_link: palm
  # The palm frame sits on the iiwa flange face, 45 mm along link 7's z (measured on link_7.stl).
  arm_tip_from_hand: {xyz: [0.0, 0.0, 0.045], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
  generator:
    # About 1.2x an adult human hand (palm 80 x 100 mm, fingers 17 mm wide).
    palm_size_m: [0.032, 0.096, 0.110]
    palm_mass_kg: 0.45
    segment_density_kg_m3: 1400  # printed shell plus embedded motors, averaged
    pad_width_m: 0.016  # 6 columns x 2.5 mm taxel pitch, plus 0.5 mm margins
    pad_proud_m: 0.0015  # the tactile module stands 1.5 mm out of the capsule, so it makes the contact
    joint_effort_nm: 2.0
    joint_velocity_rad_s: 6.0
    joint_damping: 0.05
    fingers:
      - finger: thumb
        palm_from_base: {xyz: [0.01, 0.03, 0.04], quat_xyzw: [-0.129409523, -0.482962913, -0.836516304, 0.224143868]}
        segment_lengths_m: [0.045, 0.04, 0.04]
        radius_m: 0.0105
      - finger: index
        palm_from_base: {xyz: [0.0, 0.0345, 0.11], quat_xyzw: [0.0, 0.0, 0.0, 1]}
        segment_lengths_m: [0.05, 0.04]
        radius_m: 0.0095
      - finger: middle
        palm_from_base: {xyz: [0.0, 0.0115, 0.112], quat_xyzw: [0.0, 0.0, 0.0, 1]}
        segment_lengths_m: [0.054, 0.042]
        radius_m: 0.0095
      - finger: ring
        palm_from_base: {xyz: [0.0, -0.0115, 0.11], quat_xyzw: [0.0, 0.0, 0.0, 1]}
        segment_lengths_m: [0.05, 0.04]
        radius_m: 0.0095
      - finger: pinky
        palm_from_base: {xyz: [0.0, -0.0345, 0.102], quat_xyzw: [0.0, 0.0, 0.0, 1]}
        segment_lengths_m: [0.042, 0.038]
        radius_m: 0.0085

# The joints of q (23, rad), in order: 7 arm joints, then the 16 hand joints finger by finger.
joints:
  - {name: lbr_iiwa_joint_1, lower: -2.96705972839, upper: 2.96705972839}
  - {name: lbr_iiwa_joint_2, lower: -2.09439510239, upper: 2.09439510239}
  - {name: lbr_iiwa_joint_3, lower: -2.96705972839, upper: 2.96705972839}
  - {name: lbr_iiwa_joint_4, lower: -2.09439510239, upper: 2.09439510239}
  - {name: lbr_iiwa_joint_5, lower: -2.96705972839, upper: 2.96705972839}
  - {name: lbr_iiwa_joint_6, lower: -2.09439510239, upper: 2.09439510239}
  - {name: lbr_iiwa_joint_7, lower: -3.05432619099, upper: 3.05432619099}
  - {name: thumb_cmc_spread, lower: 0.0, upper: 1.75}
  - {name: thumb_cmc_flex, lower: -0.35, upper: 1.2}
  - {name: thumb_mcp_flex, lower: -0.2, upper: 1.2}
  - {name: thumb_ip_flex, lower: -0.2, upper: 1.4}
  - {name: index_mcp_spread, lower: -0.35, upper: 0.35}
  - {name: index_mcp_flex, lower: -0.2, upper: 1.6}
  - {name: index_pip_flex, lower: -0.1, upper: 1.75}
  - {name: middle_mcp_spread, lower: -0.35, upper: 0.35}
  - {name: middle_mcp_flex, lower: -0.2, upper: 1.6}
  - {name: middle_pip_flex, lower: -0.1, upper: 1.75}
  - {name: ring_mcp_spread, lower: -0.35, upper: 0.35}
  - {name: ring_mcp_flex, lower: -0.2, upper: 1.6}
  - {name: ring_pip_flex, lower: -0.1, upper: 1.75}
  - {name: pinky_mcp_spread, lower: -0.35, upper: 0.35}
  - {name: pinky_mcp_flex, lower: -0.2, upper: 1.6}
  - {name: pinky_pip_flex, lower: -0.1, upper: 1.75}

# The 16 joints of the hand action a_h, in order.
hand_action_joints:
  - thumb_cmc_spread
  - thumb_cmc_flex
  - thumb_mcp_flex
  - thumb_ip_flex
  - index_mcp_spread
  - index_mcp_flex
  - index_pip_flex
  - middle_mcp_spread
  - middle_mcp_flex
  - middle_pip_flex
  - ring_mcp_spread
  - ring_mcp_flex
  - ring_pip_flex
  - pinky_mcp_spread
  - pinky_mcp_flex
  - pinky_pip_flex

ee_link: palm
# R_ref of the 6-D EE pose: palm z (fingers) along base +x, palm x (palm normal) along +y, thumb up
# (+z): the side grasp of a glass in front of the robot, so pour / shake / rotate stay far from pi.
ee_reference: {quat_xyzw: [0.5, 0.5, 0.5, 0.5]}
# The arm base is bolted to the table top: objects stand at z = 0 around x = 0.6 m, y = 0.
table_top_z_m: 0.0
robot_rate_hz: 100

tactile:
  rate_hz: 30  # PaXini driver rate
  force_ranges_n: {fx: [-15, 15], fy: [-15, 15], fz: [0, 25]}  # authors' normalisation ranges
  # Pad frame: x from the fingertip towards the palm (rows), y towards the thumb side (columns),
  # z out of the gripping surface. Each sits on the outer face of its segment's tactile module.
  pads:
    - {name: thumb_tip, finger: thumb, kind: tip, link: thumb_distal, rows: 12, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.012, 0.0, 0.02], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 0, image_col: 0}
    - {name: index_tip, finger: index, kind: tip, link: index_distal, rows: 12, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.02], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 0, image_col: 6}
    - {name: middle_tip, finger: middle, kind: tip, link: middle_distal, rows: 12, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.021], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 0, image_col: 12}
    - {name: ring_tip, finger: ring, kind: tip, link: ring_distal, rows: 12, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.02], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 0, image_col: 18}
    - {name: pinky_tip, finger: pinky, kind: tip, link: pinky_distal, rows: 12, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.01, 0.0, 0.019], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 0, image_col: 24}
    - {name: thumb_pad, finger: thumb, kind: pad, link: thumb_proximal, rows: 10, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.012, 0.0, 0.02], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 12, image_col: 0}
    - {name: index_pad, finger: index, kind: pad, link: index_proximal, rows: 10, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.025], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 12, image_col: 6}
    - {name: middle_pad, finger: middle, kind: pad, link: middle_proximal, rows: 10, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.027], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 12, image_col: 12}
    - {name: ring_pad, finger: ring, kind: pad, link: ring_proximal, rows: 10, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.011, 0.0, 0.025], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 12, image_col: 18}
    - {name: pinky_pad, finger: pinky, kind: pad, link: pinky_proximal, rows: 10, cols: 6, pitch_m: 0.0025,
       link_from_pad: {xyz: [0.01, 0.0, 0.021], quat_xyzw: [0.0, 0.707106781, 0.0, 0.707106781]}, image_row: 12, image_col: 24}

# RealSense D435 colour/depth at 640x480 (depth aligned to colour), OpenCV optical frames.
cameras:
  # On the thumb side of the flange, 70 mm off link 7's axis, looking along the fingers and 30 deg
  # towards the palm's thumb side; in the reference pose that is forwards and down onto the object.
  - name: wrist
    parent: lbr_iiwa_link_7
    parent_from_camera: {xyz: [-0.02, 0.07, 0.03], quat_xyzw: [0.0, -0.258819045, 0.965925826, 0.0]}
    width: 424
    height: 240
    fx: 307.5
    fy: 307.5
    cx: 212.0
    cy: 120.0
    depth_scale_m: 0.001
    rate_hz: 30
  # Across the table, at [1.25, -0.45, 0.5] m in the base frame, looking at [0.6, 0.0, 0.08] m.
  - name: table
    parent: base
    parent_from_camera: {xyz: [1.25, -0.45, 0.5], quat_xyzw: [-0.759181584, -0.397775428, 0.239101903, 0.456342319]}
    width: 424
    height: 240
    fx: 307.5
    fy: 307.5
    cx: 212.0
    cy: 120.0
    depth_scale_m: 0.001
    rate_hz: 30

glove:
  # Manus Core ergonomics channels (degrees), in the CSV's column order.
  channels: [Thumb_CMC_Spread, Thumb_CMC_Flex, Thumb_PIP_Flex, Thumb_DIP_Flex,
             Index_MCP_Spread, Index_MCP_Flex, Index_PIP_Flex, Index_DIP_Flex,
             Middle_MCP_Spread, Middle_MCP_Flex, Middle_PIP_Flex, Middle_DIP_Flex,
             Ring_MCP_Spread, Ring_MCP_Flex, Ring_PIP_Flex, Ring_DIP_Flex,
             Pinky_MCP_Spread, Pinky_MCP_Flex, Pinky_PIP_Flex, Pinky_DIP_Flex]
  # q = scale * glove + offset; 0.0174533 rad per degree is a one-to-one retargeting, to be calibrated.
  # Manus names the thumb's MCP and IP joints PIP and DIP. Our fingers' distal joint follows PIP.
  mapping:
    - {joint: thumb_cmc_spread, channel: Thumb_CMC_Spread, scale: 0.0174533, offset: 0.0}
    - {joint: thumb_cmc_flex, channel: Thumb_CMC_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: thumb_mcp_flex, channel: Thumb_PIP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: thumb_ip_flex, channel: Thumb_DIP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: index_mcp_spread, channel: Index_MCP_Spread, scale: 0.0174533, offset: 0.0}
    - {joint: index_mcp_flex, channel: Index_MCP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: index_pip_flex, channel: Index_PIP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: middle_mcp_spread, channel: Middle_MCP_Spread, scale: 0.0174533, offset: 0.0}
    - {joint: middle_mcp_flex, channel: Middle_MCP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: middle_pip_flex, channel: Middle_PIP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: ring_mcp_spread, channel: Ring_MCP_Spread, scale: 0.0174533, offset: 0.0}
    - {joint: ring_mcp_flex, channel: Ring_MCP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: ring_pip_flex, channel: Ring_PIP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: pinky_mcp_spread, channel: Pinky_MCP_Spread, scale: 0.0174533, offset: 0.0}
    - {joint: pinky_mcp_flex, channel: Pinky_MCP_Flex, scale: 0.0174533, offset: 0.0}
    - {joint: pinky_pip_flex, channel: Pinky_PIP_Flex, scale: 0.0174533, offset: 0.0}

mocap:
  rigid_body: RightWrist
  rate_hz: 120
  # Motive's world is Y-up; +90 deg about x takes its y to the base's z. Placeholder origin: replace by
  # your calibration.
  base_from_mocap: {xyz: [0.0, 0.0, 0.0], quat_xyzw: [0.707106781, 0.0, 0.0, 0.707106781]}
  rigid_body_from_ee: {xyz: [0.0, 0.0, 0.0], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
