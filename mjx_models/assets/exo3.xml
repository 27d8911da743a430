<!-- exo3: 3-DoF soft pneumatic cable-driven upper-limb exoskeleton worn by a human arm.
     Units: m, kg, s, rad. z up; the arm hangs along -z at zero angles.
     Python str.format fills the braced fields from the user's anthropometrics. -->
<mujoco model="exo3">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint damping="{joint_damping}" armature="0.01" limited="true"/>
    <site size="0.012" rgba="0.9 0.6 0.1 1"/>
  </default>
  <worldbody>
    <camera name="overview" pos="1.6 -1.3 1.4" mode="targetbody" target="upper_arm"/>
    <light pos="0 -1.5 2.5" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 0" rgba="0.85 0.85 0.85 1"/>
    <geom name="torso" type="box" size="0.12 0.08 0.25" pos="0 -0.2 1.15" rgba="0.6 0.6 0.7 1"/>
    <body name="upper_arm" pos="0 0 1.4">
      <joint name="shoulder_flexion" axis="0 -1 0" range="-20 170"/>
      <joint name="shoulder_abduction" axis="1 0 0" range="-10 150"/>
      <inertial pos="0 0 {ua_com_neg}" mass="{ua_mass}" diaginertia="{ua_inertia}"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0 {ua_len_neg}" size="0.045" rgba="0.9 0.75 0.65 1"/>
      <site name="imu_biceps" pos="0.05 0 {ua_half_neg}"/>
      <site name="imu_delt_ant" pos="0.045 0 {ua_sixth_neg}"/>
      <site name="imu_delt_med" pos="0 0.05 {ua_sixth_neg}" quat="0.7071 0 0 0.7071"/>
      <body name="exo_upper" pos="0 0 {ua_half_neg}">
        <inertial pos="0 0 0" mass="0.3" diaginertia="0.001 0.001 0.0005"/>
        <geom type="cylinder" size="0.055 0.06" rgba="0.2 0.4 0.8 0.6"/>
      </body>
      <body name="forearm" pos="0 0 {ua_len_neg}">
        <joint name="elbow_flexion" axis="0 -1 0" range="0 145"/>
        <inertial pos="0 0 {fa_com_neg}" mass="{fa_mass}" diaginertia="{fa_inertia}"/>
        <geom name="forearm" type="capsule" fromto="0 0 0 0 0 {fa_len_neg}" size="0.035" rgba="0.9 0.75 0.65 1"/>
        <body name="exo_fore" pos="0 0 {fa_half_neg}">
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.0006 0.0006 0.0003"/>
          <geom type="cylinder" size="0.045 0.05" rgba="0.2 0.4 0.8 0.6"/>
        </body>
        <body name="hand" pos="0 0 {fa_len_neg}">
          <inertial pos="0 0 {ha_com_neg}" mass="{ha_mass}" diaginertia="{ha_inertia}"/>
          <geom name="hand" type="box" size="0.02 0.045 0.05" pos="0 0 {ha_com_neg}" rgba="0.9 0.75 0.65 1"/>
          <site name="hand_load" pos="0 0 {ha_com_neg}"/>
          <body name="load" pos="0 0 {ha_com_neg}">
            <inertial pos="0 0 0" mass="{load_mass}" diaginertia="1e-6 1e-6 1e-6"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder_flexion" joint="shoulder_flexion" gear="1"/>
    <motor name="shoulder_abduction" joint="shoulder_abduction" gear="1"/>
    <motor name="elbow_flexion" joint="elbow_flexion" gear="1"/>
  </actuator>
  <sensor>
    <jointpos name="enc_shoulder_flexion" joint="shoulder_flexion"/>
    <jointpos name="enc_shoulder_abduction" joint="shoulder_abduction"/>
    <jointpos name="enc_elbow_flexion" joint="elbow_flexion"/>
    <jointvel name="vel_shoulder_flexion" joint="shoulder_flexion"/>
    <jointvel name="vel_shoulder_abduction" joint="shoulder_abduction"/>
    <jointvel name="vel_elbow_flexion" joint="elbow_flexion"/>
    <gyro name="gyro_biceps" site="imu_biceps"/>
    <gyro name="gyro_delt_med" site="imu_delt_med"/>
    <gyro name="gyro_delt_ant" site="imu_delt_ant"/>
  </sensor>
</mujoco>
