<?xml version="1.0"?>
<!-- Spot with its 6-DOF arm: kinematic and inertial facts of the Boston Dynamics Spot
     (offsets, axes, ranges, masses) with primitive geometry. One description for the
     MuJoCo simulation (sim/model.py) and the Pinocchio/placo IK (ik/).
     Frames: x forward, y left, z up; metres, radians, kilograms. -->
<robot name="spot_arm">
  <mujoco>
    <compiler fusestatic="false" discardvisual="true" balanceinertia="true" strippath="false"/>
  </mujoco>
  <link name="body">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="32.86"/>
      <inertia ixx="0.131" ixy="0" ixz="0" iyy="0.131" iyz="0" izz="0.131"/>
    </inertial>
    <visual name="body_shell_visual">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="1.1 0.5 0.19"/></geometry>
    </visual>
    <collision name="body_shell_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="1.1 0.5 0.19"/></geometry>
    </collision>
  </link>
  <link name="fl_hip">
    <inertial>
      <origin xyz="0 0.05 0" rpy="0 0 0"/>
      <mass value="1.68"/>
      <inertia ixx="0.0028" ixy="0" ixz="0" iyy="0.003416" iyz="0" izz="0.003416"/>
    </inertial>
    <visual name="fl_hip_visual">
      <origin xyz="0 0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </visual>
    <collision name="fl_hip_collision">
      <origin xyz="0 0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>
  <joint name="fl_hx" type="revolute">
    <parent link="body"/>
    <child link="fl_hip"/>
    <origin xyz="0.29785 0.055 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="fl_uleg">
    <inertial>
      <origin xyz="0.012 0 -0.16" rpy="0 0 0"/>
      <mass value="2.34"/>
      <inertia ixx="0.0262275" ixy="0" ixz="0" iyy="0.02652" iyz="0" izz="0.0022035"/>
    </inertial>
    <visual name="fl_uleg_visual">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </visual>
    <collision name="fl_uleg_collision">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </collision>
  </link>
  <joint name="fl_hy" type="revolute">
    <parent link="fl_hip"/>
    <child link="fl_uleg"/>
    <origin xyz="0 0.1108 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.898845" upper="2.29511" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="fl_lleg">
    <inertial>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00340667" ixy="0" ixz="0" iyy="0.00340667" iyz="0" izz="7e-05"/>
    </inertial>
    <visual name="fl_lleg_visual">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </visual>
    <collision name="fl_lleg_collision">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </collision>
    <visual name="fl_foot_visual">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </visual>
    <collision name="fl_foot_collision">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </collision>
  </link>
  <joint name="fl_kn" type="revolute">
    <parent link="fl_uleg"/>
    <child link="fl_lleg"/>
    <origin xyz="0.025 0 -0.32" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7929" upper="-0.254801" effort="115" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="fr_hip">
    <inertial>
      <origin xyz="0 -0.05 0" rpy="0 0 0"/>
      <mass value="1.68"/>
      <inertia ixx="0.0028" ixy="0" ixz="0" iyy="0.003416" iyz="0" izz="0.003416"/>
    </inertial>
    <visual name="fr_hip_visual">
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </visual>
    <collision name="fr_hip_collision">
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>
  <joint name="fr_hx" type="revolute">
    <parent link="body"/>
    <child link="fr_hip"/>
    <origin xyz="0.29785 -0.055 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="fr_uleg">
    <inertial>
      <origin xyz="0.012 0 -0.16" rpy="0 0 0"/>
      <mass value="2.34"/>
      <inertia ixx="0.0262275" ixy="0" ixz="0" iyy="0.02652" iyz="0" izz="0.0022035"/>
    </inertial>
    <visual name="fr_uleg_visual">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </visual>
    <collision name="fr_uleg_collision">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </collision>
  </link>
  <joint name="fr_hy" type="revolute">
    <parent link="fr_hip"/>
    <child link="fr_uleg"/>
    <origin xyz="0 -0.1108 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.898845" upper="2.29511" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="fr_lleg">
    <inertial>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00340667" ixy="0" ixz="0" iyy="0.00340667" iyz="0" izz="7e-05"/>
    </inertial>
    <visual name="fr_lleg_visual">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </visual>
    <collision name="fr_lleg_collision">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </collision>
    <visual name="fr_foot_visual">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </visual>
    <collision name="fr_foot_collision">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </collision>
  </link>
  <joint name="fr_kn" type="revolute">
    <parent link="fr_uleg"/>
    <child link="fr_lleg"/>
    <origin xyz="0.025 0 -0.32" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7929" upper="-0.254801" effort="115" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hl_hip">
    <inertial>
      <origin xyz="0 0.05 0" rpy="0 0 0"/>
      <mass value="1.68"/>
      <inertia ixx="0.0028" ixy="0" ixz="0" iyy="0.003416" iyz="0" izz="0.003416"/>
    </inertial>
    <visual name="hl_hip_visual">
      <origin xyz="0 0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </visual>
    <collision name="hl_hip_collision">
      <origin xyz="0 0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>
  <joint name="hl_hx" type="revolute">
    <parent link="body"/>
    <child link="hl_hip"/>
    <origin xyz="-0.29785 0.055 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hl_uleg">
    <inertial>
      <origin xyz="0.012 0 -0.16" rpy="0 0 0"/>
      <mass value="2.34"/>
      <inertia ixx="0.0262275" ixy="0" ixz="0" iyy="0.02652" iyz="0" izz="0.0022035"/>
    </inertial>
    <visual name="hl_uleg_visual">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </visual>
    <collision name="hl_uleg_collision">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </collision>
  </link>
  <joint name="hl_hy" type="revolute">
    <parent link="hl_hip"/>
    <child link="hl_uleg"/>
    <origin xyz="0 0.1108 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.898845" upper="2.29511" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hl_lleg">
    <inertial>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00340667" ixy="0" ixz="0" iyy="0.00340667" iyz="0" izz="7e-05"/>
    </inertial>
    <visual name="hl_lleg_visual">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </visual>
    <collision name="hl_lleg_collision">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </collision>
    <visual name="hl_foot_visual">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </visual>
    <collision name="hl_foot_collision">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </collision>
  </link>
  <joint name="hl_kn" type="revolute">
    <parent link="hl_uleg"/>
    <child link="hl_lleg"/>
    <origin xyz="0.025 0 -0.32" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7929" upper="-0.254801" effort="115" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hr_hip">
    <inertial>
      <origin xyz="0 -0.05 0" rpy="0 0 0"/>
      <mass value="1.68"/>
      <inertia ixx="0.0028" ixy="0" ixz="0" iyy="0.003416" iyz="0" izz="0.003416"/>
    </inertial>
    <visual name="hr_hip_visual">
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </visual>
    <collision name="hr_hip_collision">
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>
  <joint name="hr_hx" type="revolute">
    <parent link="body"/>
    <child link="hr_hip"/>
    <origin xyz="-0.29785 -0.055 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hr_uleg">
    <inertial>
      <origin xyz="0.012 0 -0.16" rpy="0 0 0"/>
      <mass value="2.34"/>
      <inertia ixx="0.0262275" ixy="0" ixz="0" iyy="0.02652" iyz="0" izz="0.0022035"/>
    </inertial>
    <visual name="hr_uleg_visual">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </visual>
    <collision name="hr_uleg_collision">
      <origin xyz="0.0125 0 -0.16" rpy="0 -0.078 0"/>
      <geometry><box size="0.07 0.06 0.36"/></geometry>
    </collision>
  </link>
  <joint name="hr_hy" type="revolute">
    <parent link="hr_hip"/>
    <child link="hr_uleg"/>
    <origin xyz="0 -0.1108 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.898845" upper="2.29511" effort="45" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="hr_lleg">
    <inertial>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00340667" ixy="0" ixz="0" iyy="0.00340667" iyz="0" izz="7e-05"/>
    </inertial>
    <visual name="hr_lleg_visual">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </visual>
    <collision name="hr_lleg_collision">
      <origin xyz="0 0 -0.168" rpy="0 0 0"/>
      <geometry><cylinder radius="0.018" length="0.336"/></geometry>
    </collision>
    <visual name="hr_foot_visual">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </visual>
    <collision name="hr_foot_collision">
      <origin xyz="0 0 -0.3365" rpy="0 0 0"/>
      <geometry><sphere radius="0.036"/></geometry>
    </collision>
  </link>
  <joint name="hr_kn" type="revolute">
    <parent link="hr_uleg"/>
    <child link="hr_lleg"/>
    <origin xyz="0.025 0 -0.32" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7929" upper="-0.254801" effort="115" velocity="12"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="arm_link_sh0">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="2.3364"/>
      <inertia ixx="0.00490644" ixy="0" ixz="0" iyy="0.00490644" iyz="0" izz="0.00420552"/>
    </inertial>
    <visual name="arm_sh0_visual">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
    </visual>
    <collision name="arm_sh0_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
    </collision>
  </link>
  <joint name="arm_sh0" type="revolute">
    <parent link="body"/>
    <child link="arm_link_sh0"/>
    <origin xyz="0.292 0 0.188" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.61799" upper="3.14159" effort="90" velocity="3.0"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="arm_link_sh1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2596"/>
      <inertia ixx="0.0003245" ixy="0" ixz="0" iyy="0.000378583" iyz="0" izz="0.000378583"/>
    </inertial>
    <visual name="arm_sh1_visual">
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.055" length="0.11"/></geometry>
    </visual>
    <collision name="arm_sh1_collision">
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.055" length="0.11"/></geometry>
    </collision>
  </link>
  <joint name="arm_sh1" type="revolute">
    <parent link="arm_link_sh0"/>
    <child link="arm_link_sh1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="0.523599" effort="181" velocity="3.0"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="arm_link_hr0">
    <inertial>
      <origin xyz="0.17 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00064" ixy="0" ixz="0" iyy="0.00795882" iyz="0" izz="0.00795882"/>
    </inertial>
    <visual name="arm_hr0_visual">
      <origin xyz="0.17 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.26"/></geometry>
    </visual>
    <collision name="arm_hr0_collision">
      <origin xyz="0.17 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.26"/></geometry>
    </collision>
  </link>
  <joint name="arm_hr0" type="fixed">
    <parent link="arm_link_sh1"/>
    <child link="arm_link_hr0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="arm_link_el0">
    <inertial>
      <origin xyz="0.06 0 0.05" rpy="0 0 0"/>
      <mass value="0.725"/>
      <inertia ixx="0.000900208" ixy="0" ixz="0" iyy="0.00215083" iyz="0" izz="0.00184271"/>
    </inertial>
    <visual name="arm_el0_visual">
      <origin xyz="0.04 0 0.04" rpy="0 -0.4 0"/>
      <geometry><box size="0.14 0.07 0.09"/></geometry>
    </visual>
    <collision name="arm_el0_collision">
      <origin xyz="0.04 0 0.04" rpy="0 -0.4 0"/>
      <geometry><box size="0.14 0.07 0.09"/></geometry>
    </collision>
  </link>
  <joint name="arm_el0" type="revolute">
    <parent link="arm_link_hr0"/>
    <child link="arm_link_el0"/>
    <origin xyz="0.3385 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="3.14159" effort="90" velocity="3.0"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="arm_link_el1">
    <inertial>
      <origin xyz="-0.18 0 0" rpy="0 0 0"/>
      <mass value="0.725"/>
      <inertia ixx="0.00058" ixy="0" ixz="0" iyy="0.0057275" iyz="0" izz="0.0057275"/>
    </inertial>
    <visual name="arm_el1_visual">
      <origin xyz="-0.17 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.037" length="0.28"/></geometry>
    </visual>
    <collision name="arm_el1_collision">
      <origin xyz="-0.17 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.037" length="0.28"/></geometry>
    </collision>
  </link>
  <joint name="arm_el1" type="revolute">
    <parent link="arm_link_el0"/>
    <child link="arm_link_el1"/>
    <origin xyz="0.4033 0 0.075" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.79253" upper="2.79253" effort="30" velocity="3.0"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="arm_link_wr0">
    <inertial>
      <origin xyz="0.03 0 0" rpy="0 0 0"/>
      <mass value="0.98"/>
      <inertia ixx="0.000784" ixy="0" ixz="0" iyy="0.000914667" iyz="0" izz="0.000914667"/>
    </inertial>
    <visual name="arm_wr0_visual">
      <origin xyz="0.01 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.042" length="0.08"/></geometry>
    </visual>
    <collision name="arm_wr0_collision">
      <origin xyz="0.01 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.042" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="arm_wr0" type="revolute">
    <parent link="arm_link_el1"/>
    <child link="arm_link_wr0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8326" upper="1.8326" effort="30" velocity="3.0"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="arm_link_wr1">
    <inertial>
      <origin xyz="0.07 0 -0.01" rpy="0 0 0"/>
      <mass value="0.785"/>
      <inertia ixx="0.000654167" ixy="0" ixz="0" iyy="0.0011775" iyz="0" izz="0.00136067"/>
    </inertial>
    <visual name="arm_wr1_housing_visual">
      <origin xyz="0.07 0 0" rpy="0 0 0"/>
      <geometry><box size="0.1 0.08 0.06"/></geometry>
    </visual>
    <collision name="arm_wr1_housing_collision">
      <origin xyz="0.07 0 0" rpy="0 0 0"/>
      <geometry><box size="0.1 0.08 0.06"/></geometry>
    </collision>
    <visual name="arm_jaw_fixed_visual">
      <origin xyz="0.167 0 -0.009" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.012"/></geometry>
    </visual>
    <collision name="arm_jaw_fixed_collision">
      <origin xyz="0.167 0 -0.009" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.012"/></geometry>
    </collision>
  </link>
  <joint name="arm_wr1" type="revolute">
    <parent link="arm_link_wr0"/>
    <child link="arm_link_wr1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.87979" upper="2.87979" effort="30" velocity="3.0"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="arm_link_fngr">
    <inertial>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="4.40667e-05" ixy="0" ixz="0" iyy="0.000169067" iyz="0" izz="0.000208333"/>
    </inertial>
    <visual name="arm_jaw_finger_visual">
      <origin xyz="0.05 0 -0.0085" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.012"/></geometry>
    </visual>
    <collision name="arm_jaw_finger_collision">
      <origin xyz="0.05 0 -0.0085" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.012"/></geometry>
    </collision>
  </link>
  <joint name="arm_f1x" type="revolute">
    <parent link="arm_link_wr1"/>
    <child link="arm_link_fngr"/>
    <origin xyz="0.11745 0 0.01482" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.57" upper="0" effort="16" velocity="10"/>
    <dynamics damping="0.1"/>
  </joint>
  <link name="arm_tool">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/>
    </inertial>
  </link>
  <joint name="arm_tool_joint" type="fixed">
    <parent link="arm_link_wr1"/>
    <child link="arm_tool"/>
    <origin xyz="0.19 0 0" rpy="0 0 0"/>
  </joint>

</robot>
