<?xml version="1.0" encoding="utf-8"?>
<!--
  matedit test scene: the Cornell box of cornell.xml (same room, camera, light and walls; see
  scenes/README.md) with the Stanford Bunny (meshes/stanford-bunny.ply: all 69,451 scanned triangles, open
  holes in its base, smooth vertex normals) as an opaque glossy Phong object in place of the box, scaled
  to 0.80 tall and standing on the floor.
  Override with mi.load_file(path, optimize=False, width=..., height=..., spp=...).
-->
<scene version="3.0.0">
    <default name="width" value="256"/>
    <default name="height" value="256"/>
    <default name="spp" value="64"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.01"/>
        <float name="far_clip" value="100"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3.8" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="point" id="light">
        <point name="position" x="0" y="0.7" z="0.3"/>
        <rgb name="intensity" value="1.6, 1.6, 1.6"/>
    </emitter>

    <!-- walls: Mitsuba's rectangle is [-1, 1]^2 in the xy plane, normal +z, UVs over [0, 1]^2 -->
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <translate y="-1"/>
        </transform>
        <bsdf type="phong" id="floor_bsdf">
            <rgb name="kd" value="0.30, 0.30, 0.30"/>
            <rgb name="ks" value="0.50, 0.50, 0.50"/>
            <float name="alpha" value="40"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="ceiling">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <translate y="1"/>
        </transform>
        <bsdf type="phong" id="ceiling_bsdf">
            <rgb name="kd" value="0.70, 0.70, 0.70"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <translate z="-1"/>
        </transform>
        <bsdf type="phong" id="back_wall_bsdf">
            <rgb name="kd" value="0.30, 0.30, 0.30"/>
            <rgb name="ks" value="0.50, 0.50, 0.50"/>
            <float name="alpha" value="80"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="left_wall">
        <transform name="to_world">
            <rotate y="1" angle="90"/>
            <translate x="-1"/>
        </transform>
        <bsdf type="phong" id="left_wall_bsdf">
            <rgb name="kd" value="0.75, 0.62, 0.08"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="right_wall">
        <transform name="to_world">
            <rotate y="1" angle="-90"/>
            <translate x="1"/>
        </transform>
        <bsdf type="phong" id="right_wall_bsdf">
            <rgb name="kd" value="0.10, 0.22, 0.65"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <!-- objects -->
    <shape type="sphere" id="sphere">
        <point name="center" x="-0.42" y="-0.68" z="0.22"/>
        <float name="radius" value="0.32"/>
        <bsdf type="phong" id="sphere_bsdf">
            <rgb name="kd" value="0.25, 0.25, 0.25"/>
            <rgb name="ks" value="0.60, 0.60, 0.60"/>
            <float name="alpha" value="150"/>
        </bsdf>
    </shape>

    <!-- Stanford Bunny: the PLY keeps the scan's coordinates (y from 0.0330 to 0.1873); scale 5.2 makes it
         0.80 tall, the translation puts its lowest point on the floor (y = -1) -->
    <shape type="ply" id="bunny">
        <string name="filename" value="meshes/stanford-bunny.ply"/>
        <transform name="to_world">
            <scale value="5.2"/>
            <rotate y="1" angle="-20"/>
            <translate x="0.42" y="-1.17153" z="-0.25"/>
        </transform>
        <bsdf type="phong" id="bunny_bsdf">
            <rgb name="kd" value="0.60, 0.52, 0.40"/>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="80"/>
        </bsdf>
    </shape>
</scene>
