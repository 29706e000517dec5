<!-- A pickable item (apple / package): a mocap body so that task logic can
     park it when collected (MJX cannot add or remove bodies per env).  Geoms sit
     directly on the mocap body, since MJX-JAX does not move children of mocap
     bodies.  contype 0 / conaffinity 4 (item bit): robots bump into items. -->
<mujoco model="item">
  <worldbody>
    <body name="item" mocap="true">
      <geom name="ball" type="sphere" size="0.1" pos="0 0 0.15" contype="0" conaffinity="4"
            rgba="0.85 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
