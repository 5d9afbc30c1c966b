<?xml version="1.0" encoding="utf-8"?>
<!--
  matedit TEST scene (tests/references): scenes/cornell.xml with three lights: the point light under the
  ceiling dimmed, a spot light (cutoff 30 deg) from the upper left front aimed at the box, and a second,
  coloured point light low on the right, so that the fast path's direct light is checked with several
  lights, a spot light's shadow map and falloff and shadows cast in different directions.
  Room, camera, walls and objects exactly as in scenes/cornell.xml.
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
        <rgb name="intensity" value="0.6, 0.6, 0.6"/>
    </emitter>
    <emitter type="spot" id="spot">
        <transform name="to_world">
            <lookat origin="-0.7, 0.8, 0.8" target="0.3, -0.8, -0.4" up="0, 1, 0"/>
        </transform>
        <float name="cutoff_angle" value="30"/>
        <rgb name="intensity" value="3.0, 2.6, 2.0"/>
    </emitter>
    <emitter type="point" id="low_light">
        <point name="position" x="0.8" y="-0.6" z="0.6"/>
        <rgb name="intensity" value="0.15, 0.25, 0.4"/>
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

    <!-- Mitsuba's cube is [-1, 1]^3: a 0.56 x 1.1 x 0.56 box standing on the floor -->
    <shape type="cube" id="box">
        <transform name="to_world">
            <scale x="0.28" y="0.55" z="0.28"/>
            <rotate y="1" angle="-30"/>
            <translate x="0.42" y="-0.45" z="-0.38"/>
        </transform>
        <bsdf type="phong" id="box_bsdf">
            <rgb name="kd" value="0.70, 0.70, 0.68"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>
</scene>
