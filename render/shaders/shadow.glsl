// Shadow-map pass: one tile of the shadow atlas. Stores the distance from the light
// (perspective tiles) or the depth along the travel direction (orthographic tiles of a
// directional light), read back by vlm_shadow() in irradiance.glsl.

#if defined VERTEX_SHADER

uniform mat4 world_to_clip;
in vec3 in_position;
out vec3 v_world;

void main() {
    v_world = in_position;
    gl_Position = world_to_clip * vec4(in_position, 1.0);
}

#elif defined FRAGMENT_SHADER

uniform vec3 light_position;
uniform vec3 light_direction;
uniform int orthographic;
in vec3 v_world;
layout(location = 0) out float out_distance;

void main() {
    out_distance = orthographic != 0 ? dot(v_world, light_direction)
                                     : length(v_world - light_position);
}

#endif
