<?xml version="1.0"?>
<!--
  Sawyer arm + Robotiq FT300 wrist sensor + Robotiq 2F-85 gripper, to the gripper's pinch point.
  Written for this project from ../shared/facts/sawyer_2f85.toml (every number is from there; the
  test rt-controller/tests/robot_description.rs checks them against that file).
  Sources: arm joints, limits, inertials and collision primitives from RethinkRobotics/sawyer_robot
  sawyer_base.urdf.xacro (gazebo=false); FT300 height 0.0415 m (ROS-Industrial / dm_robotics);
  2F-85 mount 0.007 + 0.0038 m and pinch site 0.145 m (MuJoCo menagerie).
  Frames: the world frame is right_arm_base_link. The tool frame "pinch" has z along the approach
  direction (pointing down in a top grasp) and y along the fingers' closing direction.
-->
<robot name="sawyer_2f85">
  <link name="right_arm_base_link">
    <inertial>
      <origin xyz="-0.0006241 -2.8025E-05 0.065404" rpy="0 0 0"/>
      <mass value="2.0687"/>
      <inertia ixx="0.0067599" iyy="0.0067877" izz="0.0074031" ixy="-4.2024E-05" ixz="-6.1904E-07" iyz="1.5888E-05"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder length="0.24" radius="0.08"/></geometry>
    </collision>
  </link>

  <link name="right_l0">
    <inertial>
      <origin xyz="0.024366 0.010969 0.14363" rpy="0 0 0"/>
      <mass value="5.3213"/>
      <inertia ixx="0.053314" iyy="0.057902" izz="0.023659" ixy="0.0047093" ixz="0.011734" iyz="0.0080179"/>
    </inertial>
    <collision>
      <origin xyz="0.08 0 0.23" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
  </link>
  <joint name="right_j0" type="revolute">
    <parent link="right_arm_base_link"/>
    <child link="right_l0"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0503" upper="3.0503" effort="80.0" velocity="1.74"/>
  </joint>

  <link name="right_l1">
    <inertial>
      <origin xyz="-0.0030849 -0.026811 0.092521" rpy="0 0 0"/>
      <mass value="4.505"/>
      <inertia ixx="0.022398" iyy="0.014613" izz="0.017295" ixy="-0.00023986" ixz="-0.00029362" iyz="-0.0060875"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1225" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder length="0.14" radius="0.07"/></geometry>
    </collision>
  </link>
  <joint name="right_j1" type="revolute">
    <parent link="right_l0"/>
    <child link="right_l1"/>
    <origin xyz="0.081 0.05 0.237" rpy="-1.57079632679 1.57079632679 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.8095" upper="2.2736" effort="80.0" velocity="1.328"/>
  </joint>

  <link name="right_l2">
    <inertial>
      <origin xyz="-0.00016044 -0.014967 0.13582" rpy="0 0 0"/>
      <mass value="1.745"/>
      <inertia ixx="0.025506" iyy="0.0253" izz="0.0034179" ixy="4.4101E-06" ixz="1.4955E-05" iyz="-0.0033204"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder length="0.34" radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j2" type="revolute">
    <parent link="right_l1"/>
    <child link="right_l2"/>
    <origin xyz="0 -0.14 0.1425" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0426" upper="3.0426" effort="40.0" velocity="1.957"/>
  </joint>

  <link name="right_l3">
    <inertial>
      <origin xyz="-0.0048135 -0.0281 -0.084154" rpy="0 0 0"/>
      <mass value="2.5097"/>
      <inertia ixx="0.01016" iyy="0.0065685" izz="0.0069078" ixy="-9.7452E-06" ixz="0.00026624" iyz="0.0030316"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.01 -0.12" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j3" type="revolute">
    <parent link="right_l2"/>
    <child link="right_l3"/>
    <origin xyz="0 -0.042 0.26" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0439" upper="3.0439" effort="40.0" velocity="1.957"/>
  </joint>

  <link name="right_l4">
    <inertial>
      <origin xyz="-0.0018844 0.0069001 0.1341" rpy="0 0 0"/>
      <mass value="1.1136"/>
      <inertia ixx="0.013557" iyy="0.013555" izz="0.0013658" ixy="1.8109E-05" ixz="0.00013523" iyz="0.0010561"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder length="0.30" radius="0.045"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.01 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j4" type="revolute">
    <parent link="right_l3"/>
    <child link="right_l4"/>
    <origin xyz="0 -0.125 -0.1265" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" effort="9.0" velocity="3.485"/>
  </joint>

  <link name="right_l5">
    <inertial>
      <origin xyz="0.0061133 -0.023697 0.076416" rpy="0 0 0"/>
      <mass value="1.5625"/>
      <inertia ixx="0.0047328" iyy="0.0029676" izz="0.0031762" ixy="0.00011526" ixz="4.6269E-05" iyz="-0.0011557"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j5" type="revolute">
    <parent link="right_l4"/>
    <child link="right_l5"/>
    <origin xyz="0 0.031 0.275" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" effort="9.0" velocity="3.485"/>
  </joint>

  <link name="right_l6">
    <inertial>
      <origin xyz="-8.0726E-06 0.0085838 -0.0049566" rpy="0 0 0"/>
      <mass value="0.3292"/>
      <inertia ixx="0.00031105" iyy="0.00021549" izz="0.00035976" ixy="1.4771E-06" ixz="-3.7074E-07" iyz="-8.4533E-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0.015 -0.01" rpy="0 0 0"/>
      <geometry><cylinder length="0.05" radius="0.055"/></geometry>
    </collision>
  </link>
  <joint name="right_j6" type="revolute">
    <parent link="right_l5"/>
    <child link="right_l6"/>
    <origin xyz="0 -0.11 0.1053" rpy="-1.57079632679 -0.17453 3.1416"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.7124" upper="4.7124" effort="9.0" velocity="4.545"/>
  </joint>

  <!-- The tool flange. -->
  <link name="right_hand">
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder length="0.03" radius="0.035"/></geometry>
    </collision>
  </link>
  <joint name="right_hand" type="fixed">
    <parent link="right_l6"/>
    <child link="right_hand"/>
    <origin xyz="0 0 0.0245" rpy="0 0 1.570796"/>
  </joint>

  <!-- FT300: its sensing frame is its tool face, 0.0415 m above the flange. -->
  <link name="ft300_sensor">
    <inertial>
      <origin xyz="0 0 -0.0245" rpy="0 0 0"/>
      <mass value="0.300"/>
      <inertia ixx="0.000262" iyy="0.000265" izz="0.000219" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.02075" rpy="0 0 0"/>
      <geometry><cylinder length="0.0415" radius="0.0375"/></geometry>
    </collision>
  </link>
  <joint name="ft300_mount" type="fixed">
    <parent link="right_hand"/>
    <child link="ft300_sensor"/>
    <origin xyz="0 0 0.0415" rpy="0 0 0"/>
  </joint>

  <!-- 2F-85 body (base_mount 0.007 + base 0.0038 above the sensor face; the mount's +90° and the
       base's −90° yaw cancel). Mass: 1.205 kg FT300 + 2F-85 (FT300 manual) minus the FT300's 0.3 kg;
       centre of mass derived from the combined 76 mm. -->
  <link name="gripper_base">
    <inertial>
      <origin xyz="0 0 0.0433" rpy="0 0 0"/>
      <mass value="0.905"/>
      <inertia ixx="0.002" iyy="0.002" izz="0.001" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="gripper_mount" type="fixed">
    <parent link="ft300_sensor"/>
    <child link="gripper_base"/>
    <origin xyz="0 0 0.0108" rpy="0 0 0"/>
  </joint>

  <!-- Pinch point: the centre between the finger pads (menagerie "pinch" site). -->
  <link name="pinch"/>
  <joint name="pinch" type="fixed">
    <parent link="gripper_base"/>
    <child link="pinch"/>
    <origin xyz="0 0 0.145" rpy="0 0 0"/>
  </joint>
</robot>
