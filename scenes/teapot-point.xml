<scene version="3.0.0">
    <!-- Made by scenes/generate.py from teapot.xml: its sun replaced by a point light (the constant ambient kept). -->
    <!-- Utah teapot (Martin Newell, from the common-3d-test-models collection): handle and spout,
         self-occlusion; open patches, so the material is two-sided.  Held out of tuning; glossy.
         The mesh has no UVs: its albedo is a 3-D checker of four hues in vertex colours (teapot.ply, made
         by generate.py from teapot.obj, normalised so its bounding box fits [-1, 1]^3, centred), read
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
            <lookat origin="2.4, 1.8, 3.4" target="0, 0, 0" up="0, 1, 0" />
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
    <bsdf type="twosided" id="teapot_material">
        <bsdf type="principled">
            <texture type="mesh_attribute" name="base_color">
                <string name="name" value="vertex_color" />
            </texture>
            <float name="roughness" value="0.35" />
            <float name="metallic" value="0.0" />
            <float name="specular" value="0.5" />
        </bsdf>
    </bsdf>
    <shape type="ply" id="teapot">
        <string name="filename" value="teapot.ply" />
        <ref id="teapot_material" />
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
