<?xml version="1.0"?>
<!-- A 7-link test arm for tests/sim/test_urdf.py: offsets on every axis, tilted joint axes (unaligned with
     any frame axis), a rotated joint origin, a continuous joint, a fixed tool link and a prismatic finger
     (locked by default), so that every path of ftclab.sim.urdf's extraction is exercised. Made up
     for the tests; not a real robot. Seven moving joints, as the Panda: a run of it uses the kernel and
     the laws the Panda's runs compile (one signature per joint count and plant kind), not its own. -->
<robot name="tilted_arm">
  <link name="base"/>
  <link name="l1">
    <inertial>
      <origin xyz="0.02 -0.01 0.15" rpy="0.1 0.2 0.3"/>
      <mass value="2.5"/>
      <inertia ixx="0.03" ixy="0.001" ixz="-0.002" iyy="0.025" iyz="0.0015" izz="0.012"/>
    </inertial>
  </link>
  <link name="l2">
    <inertial>
      <origin xyz="0.2 0.01 -0.03" rpy="0 0.4 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.004" ixy="0.0" ixz="0.0005" iyy="0.03" iyz="0.0" izz="0.031"/>
    </inertial>
  </link>
  <link name="l3">
    <inertial>
      <origin xyz="0.12 0.03 0.01" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.002" ixy="0.0002" ixz="0.0" iyy="0.011" iyz="0.0001" izz="0.012"/>
    </inertial>
  </link>
  <link name="l4">
    <inertial>
      <origin xyz="0.0 0.0 0.04" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0004" ixy="0.0" ixz="0.0" iyy="0.0005" iyz="0.0" izz="0.0002"/>
    </inertial>
  </link>
  <link name="l5">
    <inertial>
      <origin xyz="0.01 0.03 0.05" rpy="0.2 0 0.1"/>
      <mass value="0.35"/>
      <inertia ixx="0.0005" ixy="0.00002" ixz="0.0" iyy="0.0004" iyz="0.00001" izz="0.0003"/>
    </inertial>
  </link>
  <link name="l6">
    <inertial>
      <origin xyz="0.04 0.0 0.02" rpy="0 -0.3 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0.0" ixz="0.00002" iyy="0.0004" iyz="0.0" izz="0.0004"/>
    </inertial>
  </link>
  <link name="l7">
    <inertial>
      <origin xyz="0.0 0.01 0.03" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0002" ixy="0.0" ixz="0.0" iyy="0.0002" iyz="0.0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="tool">
    <inertial>
      <origin xyz="0 0 0.02"/>
      <mass value="0.2"/>
      <inertia ixx="0.0001" ixy="0.0" ixz="0.0" iyy="0.0001" iyz="0.0" izz="0.00005"/>
    </inertial>
  </link>
  <link name="finger">
    <inertial>
      <origin xyz="0 0.01 0.01"/>
      <mass value="0.05"/>
      <inertia ixx="0.00001" ixy="0.0" ixz="0.0" iyy="0.00001" iyz="0.0" izz="0.00001"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="l1"/>
    <origin xyz="0.01 0.02 0.1" rpy="0 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="60" velocity="2"/>
    <dynamics damping="0.05"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0.03 0.0 0.3" rpy="1.2 -0.3 0.1"/>
    <axis xyz="0.3 0.9 0.2"/>
    <limit lower="-1.8" upper="1.6" effort="40" velocity="2"/>
    <dynamics damping="0.02"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="l2"/>
    <child link="l3"/>
    <origin xyz="0.35 0.02 -0.01" rpy="0 0.5 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="20" velocity="3"/>
    <dynamics damping="0.01"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="l3"/>
    <child link="l4"/>
    <origin xyz="0.25 0.0 0.02" rpy="0.7 0 -0.4"/>
    <axis xyz="-0.5 0.2 0.8"/>
    <limit lower="-3.0" upper="3.0" effort="5" velocity="4"/>
    <dynamics damping="0.005"/>
  </joint>
  <joint name="j5" type="revolute">
    <parent link="l4"/>
    <child link="l5"/>
    <origin xyz="0.0 0.01 0.08" rpy="-0.6 0.2 0"/>
    <axis xyz="0.6 0.0 -0.8"/>
    <limit lower="-2.8" upper="2.8" effort="5" velocity="4"/>
    <dynamics damping="0.004"/>
  </joint>
  <joint name="j6" type="revolute">
    <parent link="l5"/>
    <child link="l6"/>
    <origin xyz="0.02 0.0 0.1" rpy="0 0.9 0.3"/>
    <axis xyz="0.1 0.7 0.7"/>
    <limit lower="-2.0" upper="2.2" effort="4" velocity="4"/>
    <dynamics damping="0.003"/>
  </joint>
  <joint name="j7" type="revolute">
    <parent link="l6"/>
    <child link="l7"/>
    <origin xyz="0.07 0.02 0.0" rpy="0.4 0 -0.5"/>
    <axis xyz="-0.3 0.4 0.866"/>
    <limit lower="-3.0" upper="3.0" effort="3" velocity="5"/>
    <dynamics damping="0.002"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l7"/>
    <child link="tool"/>
    <origin xyz="0.01 0.0 0.09" rpy="0 0 0.3"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="l7"/>
    <child link="finger"/>
    <origin xyz="0.0 0.02 0.06" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.005" upper="0.04" effort="20" velocity="0.2"/>
  </joint>
</robot>
