// Area-weighted vertex normals (app/sdprt/mesh.py, area_weighted_normals, says what they are): a
// deforming object needs them at every step, and the numpy version spends most of its time
// gathering corners and building the weights.
#pragma once
#include <cstdint>

namespace sdprt {

// out (V x 3): for each vertex the sum of the cross products (b - a) x (c - a) of its faces, in
// face order, normalized (zero where the sum is zero), with the coordinates first rescaled by the
// power of two that brings them about their centre to [-1, 1] (exact; no product under- or
// overflows). Faces must index [0, V) (the caller checks).
void area_weighted_normals(const double* v, int64_t n_vertices, const int32_t* faces, int64_t n_faces,
                           double* out);

}  // namespace sdprt
