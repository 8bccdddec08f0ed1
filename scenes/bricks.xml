<scene version="3.0.0">
    <!-- A toy-brick model with studs, an axle, thin rods and 1-3 voxel gaps (scenes/assemblies.py): 8 parts' meshes, normalised to [-1, 1]^3. Lit as spot.xml. -->
    <default name="spp" value="128"/>
    <default name="res" value="256"/>
    <integrator type="path">
        <integer name="max_depth" value="3"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>
    <shape type="obj" id="bricks_red">
        <string name="filename" value="assemblies/bricks_red.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.620, 0.060, 0.050"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_blue">
        <string name="filename" value="assemblies/bricks_blue.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.050, 0.200, 0.620"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_yellow">
        <string name="filename" value="assemblies/bricks_yellow.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.850, 0.620, 0.050"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_green">
        <string name="filename" value="assemblies/bricks_green.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.100, 0.450, 0.120"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_white">
        <string name="filename" value="assemblies/bricks_white.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.820, 0.820, 0.800"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_axle">
        <string name="filename" value="assemblies/bricks_axle.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.180, 0.180, 0.200"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_rods">
        <string name="filename" value="assemblies/bricks_rods.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.300, 0.300, 0.320"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="bricks_plate">
        <string name="filename" value="assemblies/bricks_plate.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.450, 0.460, 0.480"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <emitter type="directional">
        <vector name="direction" value="-0.45, -0.75, -0.5"/>
        <rgb name="irradiance" value="3.0, 3.0, 3.0"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25"/>
    </emitter>
</scene>
