<scene version="3.0.0">
    <!-- Made by scenes/generate.py from ../fandisk.xml: its bounding box moved to half-size 1, centre (0.3, -0.2, 0.25). -->
    <!-- Fandisk (CAD part, H. Hoppe): flat faces and sharp creases; a purely diffuse material.
         Face normals keep the creases sharp. Normalised to fit [-1, 1]^3, centred. -->
    <default name="spp" value="128" />
    <default name="res" value="256" />
    <integrator type="path">
        <integer name="max_depth" value="3" />
        <boolean name="hide_emitters" value="true" />
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="45" />
        <string name="fov_axis" value="x" />
        <transform name="to_world">
            <lookat origin="3.3, 1.60002, 2.85" target="0.3, -0.199981, 0.25" up="0, 1, 0" />
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp" />
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res" />
            <integer name="height" value="$res" />
            <string name="pixel_format" value="rgba" />
            <rfilter type="box" />
        </film>
    </sensor>
    <bsdf type="diffuse" id="fandisk_material">
        <rgb name="reflectance" value="0.55, 0.62, 0.72" />
    </bsdf>
    <shape type="obj" id="fandisk">
        <string name="filename" value="../fandisk.obj" />
        <boolean name="face_normals" value="true" />
        <transform name="to_world">
            <translate x="-2.41395" y="-15.2278" z="1.34013" />
            <scale value="0.381352" />
            <translate value="-0, 1.86265e-05, -0" />
            <scale value="0.99999967" />
            <translate value="0.3, -0.2, 0.25" />
        </transform>
        <ref id="fandisk_material" />
    </shape>
    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.7, -0.5" />
        <rgb name="irradiance" value="3.0, 3.0, 3.0" />
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25" />
    </emitter>
</scene>
