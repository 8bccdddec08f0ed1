<scene version="3.0.0">
    <!-- Made by scenes/generate.py from cow.xml: its sun replaced by a point light (the constant ambient kept). -->
    <!-- Cow (Viewpoint Animation Engineering, from the common-3d-test-models collection): a smooth closed
         character mesh, held out of tuning; a purely diffuse material.
         The mesh has no UVs: its albedo is a 3-D checker of four hues in vertex colours (cow.ply, made
         by generate.py from cow.obj, normalised so its bounding box fits [-1, 1]^3, centred), read
         through a mesh_attribute texture.  Lit as spot.xml. -->
    <default name="spp" value="128" />
    <default name="res" value="256" />
    <integrator type="path">
        <integer name="max_depth" value="3" />
        <boolean name="hide_emitters" value="true" />
    </integrator>
    <!-- a preview camera (npr-mi datasets place their own cameras) -->
    <sensor type="perspective">
        <float name="fov" value="45" />
        <string name="fov_axis" value="x" />
        <transform name="to_world">
            <lookat origin="2.6, 1.5, 3.4" target="0, 0, 0" up="0, 1, 0" />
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
    <bsdf type="diffuse" id="cow_material">
        <texture type="mesh_attribute" name="reflectance">
            <string name="name" value="vertex_color" />
        </texture>
    </bsdf>
    <shape type="ply" id="cow">
        <string name="filename" value="cow.ply" />
        <ref id="cow_material" />
    </shape>
    <!-- key light: a point light 5 away, where the sun came from -->
    <emitter type="point">
        <point name="position" value="2.23331, 3.72219, 2.48146" />
        <rgb name="intensity" value="30, 30, 30" />
    </emitter>
    <!-- ambient -->
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25" />
    </emitter>
</scene>
