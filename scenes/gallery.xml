<?xml version="1.0" encoding="utf-8"?>
<!--
  matedit complex scene: a small sculpture gallery (scenes/README.md, "gallery.xml"). A room 5 wide, 2.5 high
  and 4 deep, open towards the camera (+z), with a glossy parquet floor (a bitmap kd), a glossy back wall,
  ten mesh objects from ../shared/data/meshes (ogre, beast, fandisk, a translucent rocker arm, two Utah
  teapots, two Stanford bunnies, two Spot cows) and three boxes (two plinths and a table) they stand on,
  lit by a point light under the ceiling and two spot lights. 384,914 mesh triangles; Phong exponents from
  10 to 500. Units: metres, y up, the floor at y = 0.
  The meshes in meshes/gallery-*.ply are normalised (scripts/make_scene_meshes.py): base on y = 0, centred
  on x = z = 0, height 1. So in each to_world, <scale value="h"/> makes the object h tall and the last
  <translate y="..."/> is the height of the surface it stands on. (The bunnies reuse meshes/stanford-bunny.ply,
  in its source coordinates: their first translate and scale normalise it the same way.)
  Render the translucent rocker arm with volpath (path ignores media).
  Override with mi.load_file(path, optimize=False, width=..., height=..., spp=...).
-->
<scene version="3.0.0">
    <default name="width" value="256"/>
    <default name="height" value="256"/>
    <default name="spp" value="64"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="68"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.01"/>
        <float name="far_clip" value="100"/>
        <transform name="to_world">
            <lookat origin="0, 1.35, 3.5" target="0, 0.6, -0.4" up="0, 1, 0"/>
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

    <!-- lights: a warm point light under the ceiling, two spot lights from the front corners -->
    <emitter type="point" id="ceiling_light">
        <point name="position" x="0" y="2.2" z="0.5"/>
        <rgb name="intensity" value="3.2, 3.0, 2.7"/>
    </emitter>
    <emitter type="spot" id="spot_left">
        <transform name="to_world">
            <lookat origin="-1.9, 2.3, 1.6" target="-1.3, 0.6, -1.3" up="0, 1, 0"/>
        </transform>
        <float name="cutoff_angle" value="24"/>
        <float name="beam_width" value="18"/>
        <rgb name="intensity" value="7.0, 6.4, 5.6"/>
    </emitter>
    <emitter type="spot" id="spot_right">
        <transform name="to_world">
            <lookat origin="1.9, 2.3, 1.7" target="0.1, 0.15, -0.3" up="0, 1, 0"/>
        </transform>
        <float name="cutoff_angle" value="22"/>
        <float name="beam_width" value="16"/>
        <rgb name="intensity" value="5.2, 5.6, 6.4"/>
    </emitter>

    <!-- the room: Mitsuba's rectangle is [-1, 1]^2 in the xy plane, normal +z, UVs over [0, 1]^2 -->
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <scale x="2.5" y="2.8"/>
            <rotate x="1" angle="-90"/>
            <translate z="0.8"/>
        </transform>
        <bsdf type="phong" id="floor_bsdf">
            <texture type="bitmap" name="kd">
                <string name="filename" value="textures/gallery-parquet.png"/>
            </texture>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="60"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="ceiling">
        <transform name="to_world">
            <scale x="2.5" y="2.8"/>
            <rotate x="1" angle="90"/>
            <translate y="2.5" z="0.8"/>
        </transform>
        <bsdf type="phong" id="ceiling_bsdf">
            <rgb name="kd" value="0.75, 0.75, 0.73"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <scale x="2.5" y="1.25"/>
            <translate y="1.25" z="-2"/>
        </transform>
        <bsdf type="phong" id="back_wall_bsdf">
            <rgb name="kd" value="0.28, 0.30, 0.34"/>
            <rgb name="ks" value="0.40, 0.40, 0.40"/>
            <float name="alpha" value="120"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="left_wall">
        <transform name="to_world">
            <scale x="2.8" y="1.25"/>
            <rotate y="1" angle="90"/>
            <translate x="-2.5" y="1.25" z="0.8"/>
        </transform>
        <bsdf type="phong" id="left_wall_bsdf">
            <rgb name="kd" value="0.70, 0.33, 0.20"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="right_wall">
        <transform name="to_world">
            <scale x="2.8" y="1.25"/>
            <rotate y="1" angle="-90"/>
            <translate x="2.5" y="1.25" z="0.8"/>
        </transform>
        <bsdf type="phong" id="right_wall_bsdf">
            <rgb name="kd" value="0.30, 0.50, 0.38"/>
            <rgb name="ks" value="0, 0, 0"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <!-- boxes: Mitsuba's cube is [-1, 1]^3, so scale by half the size and lift by half the height -->
    <shape type="cube" id="plinth_centre">
        <transform name="to_world">
            <scale x="0.28" y="0.35" z="0.28"/>
            <translate x="0" y="0.35" z="-1.35"/>
        </transform>
        <bsdf type="phong" id="plinth_centre_bsdf">
            <rgb name="kd" value="0.80, 0.79, 0.76"/>
            <rgb name="ks" value="0.05, 0.05, 0.05"/>
            <float name="alpha" value="15"/>
        </bsdf>
    </shape>

    <shape type="cube" id="plinth_right">
        <transform name="to_world">
            <scale x="0.3" y="0.25" z="0.3"/>
            <rotate y="1" angle="-15"/>
            <translate x="1.25" y="0.25" z="0.05"/>
        </transform>
        <bsdf type="phong" id="plinth_right_bsdf">
            <rgb name="kd" value="0.80, 0.79, 0.76"/>
            <rgb name="ks" value="0.05, 0.05, 0.05"/>
            <float name="alpha" value="15"/>
        </bsdf>
    </shape>

    <shape type="cube" id="table">
        <transform name="to_world">
            <scale x="0.55" y="0.24" z="0.32"/>
            <rotate y="1" angle="12"/>
            <translate x="-1.25" y="0.24" z="0.05"/>
        </transform>
        <bsdf type="phong" id="table_bsdf">
            <rgb name="kd" value="0.16, 0.10, 0.07"/>
            <rgb name="ks" value="0.25, 0.25, 0.25"/>
            <float name="alpha" value="40"/>
        </bsdf>
    </shape>

    <!-- the back row: ogre and beast on the floor, the fandisk on the centre plinth (0.70 high) -->
    <shape type="ply" id="ogre">
        <string name="filename" value="meshes/gallery-ogre.ply"/>
        <transform name="to_world">
            <scale value="1.3"/>
            <rotate y="1" angle="20"/>
            <translate x="-1.35" z="-1.3"/>
        </transform>
        <bsdf type="phong" id="ogre_bsdf">
            <rgb name="kd" value="0.34, 0.42, 0.26"/>
            <rgb name="ks" value="0.20, 0.20, 0.20"/>
            <float name="alpha" value="30"/>
        </bsdf>
    </shape>

    <shape type="ply" id="beast">
        <string name="filename" value="meshes/gallery-beast.ply"/>
        <transform name="to_world">
            <scale value="1.15"/>
            <rotate y="1" angle="-25"/>
            <translate x="1.4" z="-1.3"/>
        </transform>
        <bsdf type="phong" id="beast_bsdf">
            <rgb name="kd" value="0.55, 0.45, 0.35"/>
            <rgb name="ks" value="0.15, 0.15, 0.15"/>
            <float name="alpha" value="10"/>
        </bsdf>
    </shape>

    <shape type="ply" id="fandisk">
        <string name="filename" value="meshes/gallery-fandisk.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.42"/>
            <rotate y="1" angle="-30"/>
            <translate y="0.70" z="-1.35"/>
        </transform>
        <bsdf type="phong" id="fandisk_bsdf">
            <rgb name="kd" value="0.08, 0.14, 0.30"/>
            <rgb name="ks" value="0.60, 0.60, 0.60"/>
            <float name="alpha" value="300"/>
        </bsdf>
    </shape>

    <!-- the middle row: the translucent rocker arm on the floor (1 mm above it, so that the floor stays
         outside the medium), the big bunny on the right plinth (0.50 high), a chrome teapot and a small
         red bunny on the table (0.48 high) -->
    <shape type="ply" id="rocker_arm">
        <string name="filename" value="meshes/gallery-rocker-arm.ply"/>
        <transform name="to_world">
            <scale value="0.42"/>
            <rotate y="1" angle="70"/>
            <translate x="0.05" y="0.001" z="-0.3"/>
        </transform>
        <bsdf type="null" id="rocker_arm_bsdf"/>
        <medium type="homogeneous" name="interior" id="rocker_arm_medium">
            <rgb name="albedo" value="0.985, 0.96, 0.90"/>
            <rgb name="sigma_t" value="1, 1, 1"/>
            <float name="scale" value="150"/>
            <phase type="isotropic"/>
        </medium>
    </shape>

    <shape type="ply" id="bunny">
        <string name="filename" value="meshes/stanford-bunny.ply"/>
        <transform name="to_world">
            <translate x="0.0168405" y="-0.032987" z="0.001537"/>
            <scale value="3.5637"/>
            <rotate y="1" angle="-35"/>
            <translate x="1.25" y="0.50" z="0.05"/>
        </transform>
        <bsdf type="phong" id="bunny_bsdf">
            <rgb name="kd" value="0.62, 0.55, 0.44"/>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="80"/>
        </bsdf>
    </shape>

    <shape type="ply" id="teapot">
        <string name="filename" value="meshes/gallery-teapot.ply"/>
        <transform name="to_world">
            <scale value="0.26"/>
            <rotate y="1" angle="-30"/>
            <translate x="-1.05" y="0.48" z="0.08"/>
        </transform>
        <bsdf type="phong" id="teapot_bsdf">
            <rgb name="kd" value="0.04, 0.04, 0.04"/>
            <rgb name="ks" value="0.85, 0.85, 0.85"/>
            <float name="alpha" value="500"/>
        </bsdf>
    </shape>

    <shape type="ply" id="bunny_small">
        <string name="filename" value="meshes/stanford-bunny.ply"/>
        <transform name="to_world">
            <translate x="0.0168405" y="-0.032987" z="0.001537"/>
            <scale value="1.9438"/>
            <rotate y="1" angle="30"/>
            <translate x="-1.55" y="0.48" z="0.0"/>
        </transform>
        <bsdf type="phong" id="bunny_small_bsdf">
            <rgb name="kd" value="0.60, 0.10, 0.08"/>
            <rgb name="ks" value="0.25, 0.25, 0.25"/>
            <float name="alpha" value="20"/>
        </bsdf>
    </shape>

    <!-- the front row on the floor: Spot, her calf and a copper teapot -->
    <shape type="ply" id="spot">
        <string name="filename" value="meshes/gallery-spot.ply"/>
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate y="1" angle="40"/>
            <translate x="-1.0" z="1.05"/>
        </transform>
        <bsdf type="phong" id="spot_bsdf">
            <rgb name="kd" value="0.72, 0.70, 0.66"/>
            <rgb name="ks" value="0.20, 0.20, 0.20"/>
            <float name="alpha" value="60"/>
        </bsdf>
    </shape>

    <shape type="ply" id="spot_calf">
        <string name="filename" value="meshes/gallery-spot.ply"/>
        <transform name="to_world">
            <scale value="0.38"/>
            <rotate y="1" angle="-50"/>
            <translate x="1.0" z="1.15"/>
        </transform>
        <bsdf type="phong" id="spot_calf_bsdf">
            <rgb name="kd" value="0.50, 0.36, 0.22"/>
            <rgb name="ks" value="0.30, 0.30, 0.30"/>
            <float name="alpha" value="150"/>
        </bsdf>
    </shape>

    <shape type="ply" id="teapot_copper">
        <string name="filename" value="meshes/gallery-teapot.ply"/>
        <transform name="to_world">
            <scale value="0.24"/>
            <rotate y="1" angle="-120"/>
            <translate x="0.15" z="0.95"/>
        </transform>
        <bsdf type="phong" id="teapot_copper_bsdf">
            <rgb name="kd" value="0.12, 0.06, 0.04"/>
            <rgb name="ks" value="0.70, 0.42, 0.25"/>
            <float name="alpha" value="200"/>
        </bsdf>
    </shape>
</scene>
