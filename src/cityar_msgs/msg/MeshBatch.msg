# Render-ready triangles sharing one material (one draw call).
# Material id (gml:id of the X3DMaterial, or a generated default id).
string material_id
# Diffuse colour and opacity, each in [0, 1]; a textured batch's colour where its image cannot be read.
float32[4] diffuse_rgba
# Vertex positions in the local map frame (metres), x0 y0 z0 x1 y1 z1 ...; three per triangle.
float32[] vertices_map_m
# For each triangle, the index into SelectScene.Response.object_ids of the CityGML object it belongs to.
uint32[] triangle_object_index
# Texture coordinates s0 t0 s1 t1 ..., two per vertex (0..1 across the image, t up from its bottom
# row, repeated); empty when the batch is untextured.
float32[] st
# The texture image's file path on the store node's machine (absolute; the render node reads it
# there, so both run on one machine); empty when the batch is untextured or its image is not a file.
string texture_path
