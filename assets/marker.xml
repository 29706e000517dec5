<!-- A flat visual marker on the floor (targets, covered markers, hazards): a mocap
     body with one visual disc, no collision.  Its radius and colour are set by the
     task; the cylinder is never in a collision pair (contype = conaffinity = 0). -->
<mujoco model="marker">
  <worldbody>
    <body name="marker" mocap="true">
      <geom name="disc" type="cylinder" size="0.2 0.005" contype="0" conaffinity="0"
            group="1" rgba="0.9 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
