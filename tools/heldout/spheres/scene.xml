<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="10"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="35"/>
    <transform name="to_world"><lookat origin="2.2, 1.4, 3.4" target="0, 0.35, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
      <rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="floor">
    <texture type="checkerboard" name="reflectance">
      <rgb name="color0" value="0.75, 0.72, 0.65"/><rgb name="color1" value="0.12, 0.12, 0.14"/>
      <transform name="to_uv"><scale x="8" y="8"/></transform>
    </texture>
  </bsdf>
  <bsdf type="dielectric" id="glass"><float name="int_ior" value="1.5"/></bsdf>
  <bsdf type="roughconductor" id="gold"><string name="material" value="Au"/><float name="alpha" value="0.15"/></bsdf>
  <bsdf type="roughplastic" id="plastic"><rgb name="diffuse_reflectance" value="0.1, 0.3, 0.6"/><float name="alpha" value="0.08"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale x="4" y="1" z="4"/></transform><ref id="floor"/></shape>
  <shape type="sphere"><point name="center" x="-0.7" y="0.45" z="0"/><float name="radius" value="0.45"/><ref id="glass"/></shape>
  <shape type="sphere"><point name="center" x="0.35" y="0.35" z="-0.5"/><float name="radius" value="0.35"/><ref id="gold"/></shape>
  <shape type="sphere"><point name="center" x="0.55" y="0.25" z="0.6"/><float name="radius" value="0.25"/><ref id="plastic"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale x="0.35" y="1" z="0.35"/><translate x="-0.4" y="2.6" z="0.3"/></transform>
    <emitter type="area"><rgb name="radiance" value="40, 38, 34"/></emitter></shape>
  <emitter type="constant"><rgb name="radiance" value="0.25, 0.3, 0.4"/></emitter>
</scene>
