// Display pass for the viewer: exposure, clamp and sRGB encoding of the linear image.

#if defined VERTEX_SHADER

#include "fullscreen_triangle.glsl"

#elif defined FRAGMENT_SHADER

uniform sampler2D direct_image;
uniform sampler2D indirect_image;
uniform float direct_weight;
uniform float indirect_weight;
uniform float exposure;
out vec4 out_color;

vec3 srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec3 c = direct_weight * texelFetch(direct_image, px, 0).rgb
           + indirect_weight * texelFetch(indirect_image, px, 0).rgb;
    out_color = vec4(srgb(c * exposure), 1.0);
}

#endif
