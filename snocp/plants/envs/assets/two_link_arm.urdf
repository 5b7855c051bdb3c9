<?xml version="1.0"?>
<!-- A planar two-link arm moving in the horizontal plane (joint axes along z), so gravity
     does not act on the joints. Each link is a uniform rod of length 0.5 m and mass 1 kg. -->
<robot name="two_link_arm">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder length="0.05" radius="0.05"/></geometry></visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.02083" iyz="0" izz="0.02083"/>
    </inertial>
    <visual><origin xyz="0.25 0 0" rpy="0 1.5708 0"/><geometry><cylinder length="0.5" radius="0.02"/></geometry></visual>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.02083" iyz="0" izz="0.02083"/>
    </inertial>
    <visual><origin xyz="0.25 0 0" rpy="0 1.5708 0"/><geometry><cylinder length="0.5" radius="0.02"/></geometry></visual>
  </link>
  <joint name="shoulder" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
</robot>
