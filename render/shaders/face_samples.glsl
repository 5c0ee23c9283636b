// Per-face data shared by phase 1, the hemicube pass and the indirect-shadow lookup.
//
// Storage (std430, see render/_renderer.py):
//   binding 6  Phase1Faces  Phase1Face phase1_faces[T]
//   binding 7  FaceSamples  vec4 face_samples[2 T S]: for sample s of face t, at
//              2 (t S + s) the sample point (vlmfit.sample_points; order 1: the
//              centroid) and at 2 (t S + s) + 1 the real surface point in front of it
//              (vlmfit.surface_points), where shadow rays start.

#ifndef VLM_FACE_SAMPLES_GLSL
#define VLM_FACE_SAMPLES_GLSL

struct Phase1Face {
    vec4 normal;     // xyz unit, emitting side
    vec4 color;      // rgb VLM colour
    vec4 tangent;    // xyz unit, orthogonal to normal (the hemicube frame)
    vec4 bitangent;  // xyz = cross(normal, tangent)
};
layout(std430, binding = 6) readonly buffer Phase1Faces { Phase1Face phase1_faces[]; };
layout(std430, binding = 7) readonly buffer FaceSamples { vec4 face_samples[]; };

uniform int num_samples;  // S = quadrature^2 samples per face

#endif  // VLM_FACE_SAMPLES_GLSL
