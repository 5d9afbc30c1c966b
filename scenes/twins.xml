<?xml version="1.0" encoding="utf-8"?>
<!--
  matedit test scene: twin spheres (see scenes/README.md). The Cornell room of cornell.xml made
  mirror-symmetric about x = 0: both side walls light grey, two glossy spheres with EQUAL Phong BRDFs
  (separate BSDF elements of the same values) at x = -0.45 and x = +0.45, a diffuse box of another BRDF
  between them at the back, the point light and the camera on the mirror plane. A material-reach stroke on
  one sphere must reach the other; mirrored pixels are equally lit, so the edited twin can be checked
  against the paint mirrored.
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
            <rgb name="kd" value="0.60, 0.60, 0.60"/>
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
            <rgb name="kd" value="0.60, 0.60, 0.60"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <!-- objects: twin spheres with equal BRDFs, mirrored about x = 0; a box of another BRDF behind -->
    <shape type="sphere" id="twin_left">
        <point name="center" x="-0.45" y="-0.68" z="0.15"/>
        <float name="radius" value="0.32"/>
        <bsdf type="phong" id="twin_left_bsdf">
            <rgb name="kd" value="0.55, 0.30, 0.20"/>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="60"/>
        </bsdf>
    </shape>

    <shape type="sphere" id="twin_right">
        <point name="center" x="0.45" y="-0.68" z="0.15"/>
        <float name="radius" value="0.32"/>
        <bsdf type="phong" id="twin_right_bsdf">
            <rgb name="kd" value="0.55, 0.30, 0.20"/>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="60"/>
        </bsdf>
    </shape>

    <!-- Mitsuba's cube is [-1, 1]^3: a 0.5 x 0.9 x 0.4 box standing on the floor, behind the spheres -->
    <shape type="cube" id="box">
        <transform name="to_world">
            <scale x="0.25" y="0.45" z="0.2"/>
            <translate x="0" y="-0.55" z="-0.55"/>
        </transform>
        <bsdf type="phong" id="box_bsdf">
            <rgb name="kd" value="0.70, 0.70, 0.68"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>
</scene>
