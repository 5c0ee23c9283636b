// Hemicube pass (indirect shadows): the scene drawn into every view of every VLM
// surface point's hemicube in one instanced draw (instance = 5 k + view, from
// first_point), into the atlas laid out by hemicube.glsl. Clip distances keep each
// view inside its tile; min blending (no depth buffer) keeps the nearest distance.

#if defined VERTEX_SHADER

#include "hemicube.glsl"

uniform vec2 atlas_size;   // texels
uniform int first_point;
uniform float near_dist;   // metres along the view axis
in vec3 in_position;
out vec3 v_offset;
out float gl_ClipDistance[5];

void main() {
    int k = first_point + gl_InstanceID / 5;
    int view = gl_InstanceID % 5;
    Phase1Face F = phase1_faces[k / num_samples];
    vec3 d = in_position - face_samples[2 * k + 1].xyz;
    vec3 pr = vlm_hemi_project(view, vlm_hemi_local(F, d));
    ivec4 rect = vlm_hemi_rect(k, view);
    vec2 scale = vec2(rect.zw) / atlas_size;
    vec2 offset = (2.0 * vec2(rect.xy) + vec2(rect.zw)) / atlas_size - 1.0;
    gl_Position = vec4(offset * pr.z + scale * pr.xy, 0.0, pr.z);
    gl_ClipDistance[0] = pr.z - pr.x;
    gl_ClipDistance[1] = pr.z + pr.x;
    gl_ClipDistance[2] = pr.z - pr.y;
    gl_ClipDistance[3] = pr.z + pr.y;
    gl_ClipDistance[4] = pr.z - near_dist;
    v_offset = d;
}

#elif defined FRAGMENT_SHADER

in vec3 v_offset;
layout(location = 0) out float out_distance;

void main() {
    out_distance = length(v_offset);
}

#endif
