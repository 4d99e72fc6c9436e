<robot name="vcr-lab-1">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0.175 0" rpy="0 0 0"/>
      <mass value="120"/>
      <inertia ixx="4.825" ixy="0" ixz="0" iyy="7.199999999999999" iyz="0" izz="4.825"/>
    </inertial>
  </link>
  <link name="swing">
    <inertial>
      <origin xyz="0.06 0.09 0" rpy="0 0 0"/>
      <mass value="80"/>
      <inertia ixx="2.2385641025641028" ixy="0.569846153846154" ixz="0" iyy="2.7134358974358976" iyz="0" izz="1.8586666666666667"/>
    </inertial>
  </link>
  <link name="boom">
    <inertial>
      <origin xyz="-0.55 0 0" rpy="0 0 0"/>
      <mass value="40"/>
      <inertia ixx="0.048333333333332895" ixy="0" ixz="0" iyy="4.057500000000001" iyz="0" izz="4.057500000000001"/>
    </inertial>
  </link>
  <link name="arm">
    <inertial>
      <origin xyz="0 -0.425 0" rpy="0 0 0"/>
      <mass value="25"/>
      <inertia ixx="1.5154166666666666" ixy="0" ixz="0" iyy="0.02041666666666675" iyz="0" izz="1.5154166666666666"/>
    </inertial>
  </link>
  <link name="upper_gripper">
    <inertial>
      <origin xyz="0 -0.14 0" rpy="0 0 0"/>
      <mass value="2.4000000000000004"/>
      <inertia ixx="0.016218400000000004" ixy="0" ixz="0" iyy="0.001076800000000001" iyz="0" izz="0.016218400000000004"/>
    </inertial>
  </link>
  <link name="upper_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="fixed_plate">
    <inertial>
      <origin xyz="0.03 0 0" rpy="0 0 0"/>
      <mass value="4.800000000000001"/>
      <inertia ixx="0.0021536000000000007" ixy="0" ixz="0" iyy="0.002516800000000001" iyz="0" izz="0.002516800000000001"/>
    </inertial>
  </link>
  <link name="lower_gripper">
    <inertial>
      <origin xyz="0 -0.14 0" rpy="0 0 0"/>
      <mass value="2.4000000000000004"/>
      <inertia ixx="0.016218400000000004" ixy="0" ixz="0" iyy="0.001076800000000001" iyz="0" izz="0.016218400000000004"/>
    </inertial>
  </link>
  <link name="lower_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="knighthead">
    <inertial>
      <origin xyz="0.06835 0 0" rpy="0 0 0"/>
      <mass value="1.2000000000000002"/>
      <inertia ixx="0.0003872000000000001" ixy="0" ixz="0" iyy="0.002062289" iyz="0" izz="0.002062289"/>
    </inertial>
  </link>
  <link name="gripper_rods">
    <inertial>
      <origin xyz="0.0584 0 0" rpy="0 0 0"/>
      <mass value="1.2000000000000002"/>
      <inertia ixx="0.0003872000000000001" ixy="0" ixz="0" iyy="0.0015578240000000004" iyz="0" izz="0.0015578240000000004"/>
    </inertial>
  </link>
  <link name="boom_cylinder_barrel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="boom_cylinder_rod">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="arm_cylinder_barrel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="arm_cylinder_rod">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="wrist_cylinder_barrel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="wrist_cylinder_rod">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="gripper_cylinder_barrel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="gripper_cylinder_rod">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="swing_joint" type="revolute">
    <origin xyz="0 0.35 0" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="swing"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.9671" upper="2.9671" effort="5000" velocity="0.6"/>
  </joint>
  <joint name="boom_joint" type="revolute">
    <origin xyz="0.12 0.18 0" rpy="0 3.141592653589793 0"/>
    <parent link="swing"/>
    <child link="boom"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.3491" upper="0.9599" effort="5204.193623800877" velocity="0.5659364976872971"/>
  </joint>
  <joint name="arm_joint" type="revolute">
    <origin xyz="-1.1 0 0" rpy="0 0 -1.5707963267948966"/>
    <parent link="boom"/>
    <child link="arm"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.2689" upper="-0.8727" effort="3962.3886488132002" velocity="0.6020729243796641"/>
  </joint>
  <joint name="upper_gripper_joint" type="revolute">
    <origin xyz="0 -0.85 0" rpy="0 0 0"/>
    <parent link="arm"/>
    <child link="upper_gripper"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.43995" upper="1.6580499999999998" effort="1386.7155390834305" velocity="1.0874360539147139"/>
  </joint>
  <joint name="upper_tip_joint" type="revolute">
    <origin xyz="0 -0.28 0" rpy="0 0 0"/>
    <parent link="upper_gripper"/>
    <child link="upper_tip"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="gripper_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="upper_gripper"/>
    <child link="fixed_plate"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.04365" upper="0.61085" effort="239.78389267943905" velocity="2.6832418485896055"/>
  </joint>
  <joint name="lower_gripper_joint" type="revolute">
    <origin xyz="0.06 0 0" rpy="0 3.141592653589793 0"/>
    <parent link="fixed_plate"/>
    <child link="lower_gripper"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.04365" upper="0.61085" effort="239.78389267943905" velocity="2.6832418485896055"/>
    <mimic joint="gripper_joint" multiplier="1"/>
  </joint>
  <joint name="lower_tip_joint" type="revolute">
    <origin xyz="0 -0.28 0" rpy="0 0 0"/>
    <parent link="lower_gripper"/>
    <child link="lower_tip"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
    <mimic joint="upper_tip_joint" multiplier="1"/>
  </joint>
  <joint name="knighthead_joint" type="revolute">
    <origin xyz="0.0113 -0.7727 0" rpy="0 0 0"/>
    <parent link="arm"/>
    <child link="knighthead"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="gripper_rods_joint" type="revolute">
    <origin xyz="0.1367 0 0" rpy="0 0 0"/>
    <parent link="knighthead"/>
    <child link="gripper_rods"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="boom_cylinder_barrel_joint" type="revolute">
    <origin xyz="0.2662 -0.0423 0" rpy="0 0 0"/>
    <parent link="swing"/>
    <child link="boom_cylinder_barrel"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="boom_cylinder_rod_joint" type="prismatic">
    <origin xyz="0.38 0 0" rpy="0 0 0"/>
    <parent link="boom_cylinder_barrel"/>
    <child link="boom_cylinder_rod"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.33" effort="19634.954084936213" velocity="0.15"/>
  </joint>
  <joint name="arm_cylinder_barrel_joint" type="revolute">
    <origin xyz="-0.5265 0.0545 0" rpy="0 0 0"/>
    <parent link="boom"/>
    <child link="arm_cylinder_barrel"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="arm_cylinder_rod_joint" type="prismatic">
    <origin xyz="0.38 0 0" rpy="0 0 0"/>
    <parent link="arm_cylinder_barrel"/>
    <child link="arm_cylinder_rod"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.33" effort="15904.312808798328" velocity="0.15"/>
  </joint>
  <joint name="wrist_cylinder_barrel_joint" type="revolute">
    <origin xyz="-0.0376 -0.2325 0" rpy="0 0 0"/>
    <parent link="arm"/>
    <child link="wrist_cylinder_barrel"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="wrist_cylinder_rod_joint" type="prismatic">
    <origin xyz="0.418 0 0" rpy="0 0 0"/>
    <parent link="wrist_cylinder_barrel"/>
    <child link="wrist_cylinder_rod"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.231" effort="12566.370614359173" velocity="0.12"/>
  </joint>
  <joint name="gripper_cylinder_barrel_joint" type="revolute">
    <origin xyz="-0.0208 0.1293 0" rpy="0 0 0"/>
    <parent link="fixed_plate"/>
    <child link="gripper_cylinder_barrel"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="0" velocity="0"/>
  </joint>
  <joint name="gripper_cylinder_rod_joint" type="prismatic">
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
    <parent link="gripper_cylinder_barrel"/>
    <child link="gripper_cylinder_rod"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.04" effort="8042.47719318987" velocity="0.08"/>
  </joint>
</robot>
