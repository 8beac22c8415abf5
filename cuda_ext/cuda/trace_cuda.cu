// CUDA backend: the hash grid built on the device, and one warp per (vertex, 32 nodes) word.
// Every ray computes exactly what the CPU computes: the kernels call the host-device code of
// include/sdprt (triangle_cells, cell_key/cell_hash, dda, occluded_grid, hit_any, offset) and the
// file is compiled with -fmad=false, so the bits are those of the cpu backend.
#include <cuda_runtime.h>
#include <cub/cub.cuh>

#include <chrono>
#include <stdexcept>
#include <string>
#include <vector>

#include <sdprt/trace.h>

#include "../cpu/grid_cpu.h"  // auto_cell_size: the same cell size as the CPU grid
#include "cuda_api.h"
#include "device.cuh"

namespace sdprt {

namespace {

__global__ void selftest_kernel(int* out) {
  const RayPre r = make_ray(V3{0.2f, 0.2f, -1.f}, V3{0.f, 0.f, 1.f}, INFINITY);
  out[0] = hit_any(r, V3{0, 0, 0}, V3{1, 0, 0}, V3{0, 1, 0}) ? 1 : 0;
}

__global__ void gather_triangles(const float* v, const int32_t* f, int64_t nf, float* tri) {
  const int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (t >= nf) return;
  for (int c = 0; c < 3; ++c)
    for (int a = 0; a < 3; ++a) tri[9 * t + 3 * c + a] = v[3 * (int64_t)f[3 * t + c] + a];
}

__global__ void count_cells(GridView g, int64_t nf, int* ranges, uint32_t* counts) {
  const int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (t >= nf) return;
  const float* p = g.tri + 9 * t;
  int* r = ranges + 6 * t;
  triangle_cells(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), r, r + 3);
  const int64_t n = for_each_cell(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), r, r + 3, [](int, int, int) {});
  counts[t] = (uint32_t)min_(n, (int64_t)UINT32_MAX);  // saturated: the host refuses such a grid
}

__global__ void emit_pairs(GridView g, const int* ranges, const uint32_t* offsets, int64_t nf, uint64_t* keys,
                           uint32_t* tris) {
  const int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (t >= nf) return;
  const int* r = ranges + 6 * t;
  const float* p = g.tri + 9 * t;
  uint32_t o = offsets[t];
  for_each_cell(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), r, r + 3, [&](int x, int y, int z) {
    keys[o] = cell_key(x, y, z);
    tris[o] = (uint32_t)t;
    ++o;
  });
}

__global__ void insert_cells(const uint64_t* unique_keys, const uint32_t* run_start, const uint32_t* run_count,
                             int64_t n_cells, uint64_t* table, uint32_t* start, uint32_t* count, uint32_t mask) {
  const int64_t c = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (c >= n_cells) return;
  const uint64_t key = unique_keys[c];
  int xyz[3];
  key_cell(key, xyz);
  uint32_t h = cell_hash(xyz[0], xyz[1], xyz[2]) & mask;
  for (;;) {
    const unsigned long long prev = atomicCAS((unsigned long long*)&table[h], (unsigned long long)kEmptyKey,
                                              (unsigned long long)key);
    if (prev == (unsigned long long)kEmptyKey) break;
    h = (h + 1) & mask;
  }
  start[h] = run_start[c];
  count[h] = run_count[c];
}

// The 32 lanes' answers become one word of bits (__ballot_sync); lane 0 writes it and counts.
__device__ __forceinline__ void store_word(bool open, bool front, int lane, uint32_t* word_out, int valid,
                                           unsigned long long* traced, unsigned long long* skipped) {
  const uint32_t word = __ballot_sync(0xffffffffu, open);
  const uint32_t fronts = __ballot_sync(0xffffffffu, front);
  if (lane == 0) {
    *word_out = word;
    atomicAdd(traced, (unsigned long long)__popc(fronts));
    atomicAdd(skipped, (unsigned long long)(valid - __popc(fronts)));
  }
}

// One warp per (receiver, word): lane j traces node 32 w + j; the word comes from __ballot_sync.
__global__ void trace_words(GridView g, const float* pos, const double* nrm, const double* dirs, int n_dirs,
                            int64_t r0, int64_t r1, float tmax, float scale, uint32_t* bits,
                            unsigned long long* traced, unsigned long long* skipped) {
  const int W = words_per_vertex(n_dirs);
  const int64_t warp = (blockIdx.x * (int64_t)blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x & 31;
  const int64_t r = r0 + warp / W;
  const int w = (int)(warp % W);
  if (r >= r1) return;  // whole warps leave together: warp-uniform
  const int k = 32 * w + lane;
  const double* n = nrm + 3 * r;
  bool open = false, front = false;
  if (k < n_dirs) {
    const double* x = dirs + 3 * k;
    front = in_front(n, x);
    if (front) {
      const V3 o = receiver_origin(pos + 3 * r, n, scale);
      const V3 d{(float)x[0], (float)x[1], (float)x[2]};
      TraceCounters cnt;
      open = !occluded_grid(g, o, d, tmax, -1, cnt);
    }
  }
  store_word(open, front, lane, bits + r * W + w, min(32, n_dirs - 32 * w), traced, skipped);
}

// The paper's best variant: the triangles near a vertex staged in shared memory. One warp per
// receiver: its lanes gather the near field (include/sdprt/trace.h: near_box, near_cone) into the
// warp's slice of shared memory, then trace the receiver's words 32 rays at a time, each ray
// testing the staged triangles first and traversing the grid past the near box. A near field
// larger than the slice falls back to the plain traversal for that receiver.
constexpr int kNearWarps = 4;
constexpr int kNearMax = 96;
constexpr int kNearCells = (2 * kNear + 1) * (2 * kNear + 1) * (2 * kNear + 1);

__global__ void trace_near(GridView g, const float* pos, const double* nrm, const double* dirs, int n_dirs,
                           int64_t r0, int64_t r1, float tmax, float scale, uint32_t* bits,
                           unsigned long long* traced, unsigned long long* skipped) {
  __shared__ float s_tri[kNearWarps][kNearMax][9];
  __shared__ float s_cone[kNearWarps][kNearMax][4];
  __shared__ int s_count[kNearWarps];
  const int wib = threadIdx.x / 32, lane = threadIdx.x & 31;
  const int64_t r = r0 + (int64_t)blockIdx.x * kNearWarps + wib;
  if (r >= r1) return;  // whole warps leave together
  const int W = words_per_vertex(n_dirs);
  const double* n = nrm + 3 * r;
  const V3 o = receiver_origin(pos + 3 * r, n, scale);
  int box[6];
  near_box(g, o, box);
  if (lane == 0) s_count[wib] = 0;
  __syncwarp();
  for (int c = lane; c < kNearCells; c += 32) {
    const int side = 2 * kNear + 1;
    const int x = box[0] + c % side, y = box[1] + (c / side) % side, z = box[2] + c / (side * side);
    if (empty_distance(g, x, y, z) != 0) continue;
    const int64_t slot = find_slot(g.keys, g.mask, x, y, z);
    if (slot < 0) continue;
    for (uint32_t j = 0; j < g.count[slot]; ++j) {
      const uint32_t t = g.tri_index[g.start[slot] + j];
      const float* p = g.tri + 9 * (size_t)t;
      const NearCone k = near_cone(o, n, p);
      if (k.culled) continue;
      const int i = atomicAdd(&s_count[wib], 1);
      if (i >= kNearMax) continue;
      for (int q = 0; q < 9; ++q) s_tri[wib][i][q] = p[q];
      s_cone[wib][i][0] = k.ax;
      s_cone[wib][i][1] = k.ay;
      s_cone[wib][i][2] = k.az;
      s_cone[wib][i][3] = k.cmin;
    }
  }
  __syncwarp();
  const int m = s_count[wib];
  const bool staged = m <= kNearMax;
  for (int w = 0; w < W; ++w) {
    const int k = 32 * w + lane;
    bool open = false, front = false;
    if (k < n_dirs) {
      const double* xk = dirs + 3 * k;
      front = in_front(n, xk);
      if (front) {
        const V3 d{(float)xk[0], (float)xk[1], (float)xk[2]};
        const RayPre ray = make_ray(o, d, tmax);
        TraceCounters cnt;
        bool occ = false;
        if (staged) {
          for (int i = 0; i < m && !occ; ++i)
            occ = near_may_hit(s_cone[wib][i][0], s_cone[wib][i][1], s_cone[wib][i][2], s_cone[wib][i][3], d) &&
                  hit_any(ray, s_tri[wib][i]);
          if (!occ) occ = occluded_grid_ray(g, ray, o, d, tmax, -1, box, cnt);
        } else {
          occ = occluded_grid_ray(g, ray, o, d, tmax, -1, nullptr, cnt);
        }
        open = !occ;
      }
    }
    store_word(open, front, lane, bits + r * W + w, min(32, n_dirs - 32 * w), traced, skipped);
  }
}

size_t next_pow2(size_t x) {
  size_t p = 16;
  while (p < x) p <<= 1;
  return p;
}

struct Events {
  cudaEvent_t a, b;
  Events() {
    check(cudaEventCreate(&a), "event");
    check(cudaEventCreate(&b), "event");
  }
  ~Events() {
    cudaEventDestroy(a);
    cudaEventDestroy(b);
  }
  float ms() {
    float m = 0;
    check(cudaEventElapsedTime(&m, a, b), "event time");
    return m;
  }
};

}  // namespace

CudaInfo cuda_info() {
  CudaInfo i;
  i.compiled = true;
  int n = 0;
  const cudaError_t e = cudaGetDeviceCount(&n);
  if (e != cudaSuccess || n == 0) {
    i.available = false;
    i.reason = e == cudaSuccess ? "no CUDA device" : std::string("no CUDA device (") + cudaGetErrorString(e) + ")";
    cudaGetLastError();
    return i;
  }
  // once: cudaGetDeviceProperties reads every attribute, and every bake and retrace asks
  static const std::string name = [] {
    cudaDeviceProp p;
    return cudaGetDeviceProperties(&p, 0) == cudaSuccess ? std::string(p.name) : std::string();
  }();
  i.device = name;
  i.available = true;
#if defined(SDPRT_CUDA_EMU)
  i.emulated = true;
#endif
  return i;
}

int cuda_selftest() {
  const CudaInfo info = cuda_info();
  if (!info.available) throw std::runtime_error("CUDA backend cannot run: " + info.reason);
  DeviceBuffer<int> d(1);
  int h = -1;
  SDPRT_LAUNCH(selftest_kernel, 1, 1)(d.p);
  check(cudaGetLastError(), "selftest launch");
  check(cudaMemcpy(&h, d.p, sizeof(int), cudaMemcpyDeviceToHost), "selftest");
  return h;
}

CudaBakeStats cuda_bake(const CudaBakeInput& in, uint32_t* bits,
                        const std::function<void(int64_t, int64_t)>& progress) {
  const CudaInfo info = cuda_info();
  if (!info.available) throw std::runtime_error("CUDA backend cannot run: " + info.reason);
  CudaBakeStats st;
  st.device = info.device;
  const int64_t nf = in.n_faces;
  const int B = 256;
  auto blocks = [&](int64_t n) { return (unsigned)((n + B - 1) / B); };

  // grid parameters exactly as on the host (they do not change the bits, only the pruning): the
  // box of the triangles' corners (not of every vertex: unused ones would move the origin and
  // change the chosen cell), {0} without triangles, and the cell from the mesh's edges
  std::vector<float> tri_all(9 * (size_t)nf);
  for (int64_t t = 0; t < nf; ++t)
    for (int c = 0; c < 3; ++c)
      for (int a = 0; a < 3; ++a) tri_all[9 * t + 3 * c + a] = in.vertices[3 * (int64_t)in.faces[3 * t + c] + a];
  V3 lo{INFINITY, INFINITY, INFINITY}, hi{-INFINITY, -INFINITY, -INFINITY};
  for (int64_t i = 0; i < 3 * nf; ++i) {
    const V3 p = load_v3(tri_all.data() + 3 * i);
    lo = vmin(lo, p);
    hi = vmax(hi, p);
  }
  if (nf == 0) lo = hi = V3{0, 0, 0};
  const float cell = in.cell_size > 0 ? in.cell_size : auto_cell_size(tri_all.data(), nf, lo, hi);
  st.cell_size = cell;
  check_cell_size(lo, hi, cell);  // as the host grid refuses it
  check_entries_lower_bound(tri_all.data(), nf, cell, 0, false);  // (device memory: cudaMalloc fails cleanly)

  Events ev;
  check(cudaEventRecord(ev.a), "event");
  DeviceBuffer<float> d_v, d_tri(9 * (size_t)nf);
  DeviceBuffer<int32_t> d_f;
  d_v.upload(in.vertices, 3 * (size_t)in.n_vertices);
  d_f.upload(in.faces, 3 * (size_t)nf);
  if (nf) SDPRT_LAUNCH(gather_triangles, blocks(nf), B)(d_v.p, d_f.p, nf, d_tri.p);
  check(cudaGetLastError(), "gather_triangles");

  GridView g{};
  g.origin = lo;
  g.cell = cell;
  g.inv_cell = 1.0f / cell;
  g.tri = d_tri.p;
  g.tri_object = nullptr;
  g.dist = nullptr;  // the device probes the table for every cell
  DeviceBuffer<int> d_ranges(6 * (size_t)nf);
  DeviceBuffer<uint32_t> d_counts(nf + 1), d_offsets(nf + 1);
  if (nf) SDPRT_LAUNCH(count_cells, blocks(nf), B)(g, nf, d_ranges.p, d_counts.p);
  // a failed launch leaves the counts unset: name it here, not as a count past 2^32 below
  check(cudaGetLastError(), "count_cells");
  check(cudaMemset(d_counts.p + nf, 0, sizeof(uint32_t)), "memset");
  size_t tmp_bytes = 0;
  check(cub::DeviceScan::ExclusiveSum(nullptr, tmp_bytes, d_counts.p, d_offsets.p, nf + 1), "DeviceScan::ExclusiveSum");
  DeviceBuffer<unsigned char> d_tmp(tmp_bytes + 1);
  {
    // the counts summed on the host in 64 bits: the device's 32-bit prefix sums would wrap past
    // 2^32 entries, and the lists written from them would run past their buffers
    std::vector<uint32_t> counts(nf);
    if (nf) check(cudaMemcpy(counts.data(), d_counts.p, nf * sizeof(uint32_t), cudaMemcpyDeviceToHost), "counts");
    uint64_t total = 0;
    for (uint32_t c : counts) total += c;
    // CUB's run-length encoding counts its items in an int, whatever type is passed
    check_entry_count(total, (uint64_t)INT32_MAX);
  }
  check(cub::DeviceScan::ExclusiveSum(d_tmp.p, tmp_bytes, d_counts.p, d_offsets.p, nf + 1), "DeviceScan::ExclusiveSum");
  uint32_t n_entries = 0;
  check(cudaMemcpy(&n_entries, d_offsets.p + nf, sizeof(uint32_t), cudaMemcpyDeviceToHost), "entries");
  DeviceBuffer<uint64_t> d_keys(n_entries), d_keys_sorted(n_entries);
  DeviceBuffer<uint32_t> d_tris(n_entries), d_tris_sorted(n_entries);
  if (nf) SDPRT_LAUNCH(emit_pairs, blocks(nf), B)(g, d_ranges.p, d_offsets.p, nf, d_keys.p, d_tris.p);
  check(cudaGetLastError(), "emit_pairs");
  tmp_bytes = 0;
  check(cub::DeviceRadixSort::SortPairs(nullptr, tmp_bytes, d_keys.p, d_keys_sorted.p, d_tris.p, d_tris_sorted.p,
                                  (int64_t)n_entries, 0, 63), "DeviceRadixSort::SortPairs");
  d_tmp.alloc(tmp_bytes + 1);
  check(cub::DeviceRadixSort::SortPairs(d_tmp.p, tmp_bytes, d_keys.p, d_keys_sorted.p, d_tris.p, d_tris_sorted.p,
                                  (int64_t)n_entries, 0, 63), "DeviceRadixSort::SortPairs");
  DeviceBuffer<uint64_t> d_unique(n_entries + 1);
  DeviceBuffer<uint32_t> d_run_count(n_entries + 1), d_run_start(n_entries + 1);
  DeviceBuffer<int64_t> d_n_runs(1);
  tmp_bytes = 0;
  check(cub::DeviceRunLengthEncode::Encode(nullptr, tmp_bytes, d_keys_sorted.p, d_unique.p, d_run_count.p, d_n_runs.p,
                                     (int64_t)n_entries), "DeviceRunLengthEncode::Encode");
  d_tmp.alloc(tmp_bytes + 1);
  check(cub::DeviceRunLengthEncode::Encode(d_tmp.p, tmp_bytes, d_keys_sorted.p, d_unique.p, d_run_count.p, d_n_runs.p,
                                     (int64_t)n_entries), "DeviceRunLengthEncode::Encode");
  int64_t n_cells = 0;
  check(cudaMemcpy(&n_cells, d_n_runs.p, sizeof(int64_t), cudaMemcpyDeviceToHost), "cells");
  tmp_bytes = 0;
  check(cub::DeviceScan::ExclusiveSum(nullptr, tmp_bytes, d_run_count.p, d_run_start.p, n_cells), "DeviceScan::ExclusiveSum");
  d_tmp.alloc(tmp_bytes + 1);
  check(cub::DeviceScan::ExclusiveSum(d_tmp.p, tmp_bytes, d_run_count.p, d_run_start.p, n_cells), "DeviceScan::ExclusiveSum");
  const uint32_t mask = (uint32_t)(next_pow2(2 * (size_t)n_cells + 1) - 1);
  DeviceBuffer<uint64_t> d_table((size_t)mask + 1);
  DeviceBuffer<uint32_t> d_start((size_t)mask + 1), d_count((size_t)mask + 1);
  check(cudaMemset(d_table.p, 0xff, sizeof(uint64_t) * ((size_t)mask + 1)), "memset");
  check(cudaMemset(d_count.p, 0, sizeof(uint32_t) * ((size_t)mask + 1)), "memset");
  if (n_cells)
    SDPRT_LAUNCH(insert_cells, blocks(n_cells), B)(d_unique.p, d_run_start.p, d_run_count.p, n_cells, d_table.p, d_start.p,
                                         d_count.p, mask);
  check(cudaGetLastError(), "grid build");
  // box of occupied cells (from the host's ranges: the same triangle_cells the device ran)
  {
    std::vector<int> ranges(6 * (size_t)nf);
    if (nf) check(cudaMemcpy(ranges.data(), d_ranges.p, sizeof(int) * ranges.size(), cudaMemcpyDeviceToHost), "ranges");
    for (int a = 0; a < 3; ++a) g.lo[a] = INT32_MAX, g.hi[a] = INT32_MIN;
    for (int64_t t = 0; t < nf; ++t)
      for (int a = 0; a < 3; ++a) g.lo[a] = min(g.lo[a], ranges[6 * t + a]), g.hi[a] = max(g.hi[a], ranges[6 * t + 3 + a]);
    if (nf == 0)
      for (int a = 0; a < 3; ++a) g.lo[a] = 0, g.hi[a] = -1;
  }
  g.keys = d_table.p;
  g.start = d_start.p;
  g.count = d_count.p;
  g.mask = mask;
  g.tri_index = d_tris_sorted.p;
  check(cudaEventRecord(ev.b), "event");
  check(cudaEventSynchronize(ev.b), "grid build");
  st.ms_build = ev.ms();
  st.occupied_cells = (uint64_t)n_cells;
  st.grid_entries = n_entries;

  // trace, in bounded launches
  const int W = words_per_vertex(in.n_dirs);
  DeviceBuffer<float> d_pos;
  DeviceBuffer<double> d_nrm, d_dirs;
  d_pos.upload(in.pos, 3 * (size_t)in.n_recv);
  d_nrm.upload(in.nrm, 3 * (size_t)in.n_recv);
  d_dirs.upload(in.dirs, 3 * (size_t)in.n_dirs);
  DeviceBuffer<uint32_t> d_bits((size_t)in.n_recv * W);
  DeviceBuffer<unsigned long long> d_cnt(2);
  check(cudaMemset(d_cnt.p, 0, 2 * sizeof(unsigned long long)), "memset");
  // about 2^22 rays a launch keeps each launch far below any watchdog limit; the near-field kernel
  // runs a warp per receiver, so it gets at least 2^15 of them (4 x an H100's 132 SMs x 64 warps
  // resident) lest a launch at large t leave most of the device idle
  const int64_t per_rays = std::max<int64_t>(1, (int64_t)(1 << 22) / (32 * W));
  const int64_t per_launch = in.launch_receivers > 0 ? in.launch_receivers
                                                     : (in.near_field ? std::max<int64_t>(per_rays, 1 << 15) : per_rays);
  double ms = 0;
  for (int64_t r0 = 0; r0 < in.n_recv; r0 += per_launch) {
    const int64_t r1 = std::min(in.n_recv, r0 + per_launch);
    const int64_t threads = (r1 - r0) * W * 32;
    check(cudaEventRecord(ev.a), "event");
    if (in.near_field) {
      const unsigned nb = (unsigned)((r1 - r0 + kNearWarps - 1) / kNearWarps);
      SDPRT_LAUNCH(trace_near, nb, 32 * kNearWarps)(g, d_pos.p, d_nrm.p, d_dirs.p, in.n_dirs, r0, r1, in.tmax, in.scale,
                                          d_bits.p, d_cnt.p, d_cnt.p + 1);
    } else {
      SDPRT_LAUNCH(trace_words, blocks(threads), B)(g, d_pos.p, d_nrm.p, d_dirs.p, in.n_dirs, r0, r1, in.tmax, in.scale,
                                          d_bits.p, d_cnt.p, d_cnt.p + 1);
    }
    check(cudaGetLastError(), "trace launch");
    check(cudaEventRecord(ev.b), "event");
    check(cudaEventSynchronize(ev.b), "trace");
    ms += ev.ms();
    ++st.launches;
    if (progress) progress(r1, in.n_recv);
  }
  st.ms_trace = ms;
  if (in.n_recv)
    check(cudaMemcpy(bits, d_bits.p, sizeof(uint32_t) * (size_t)in.n_recv * W, cudaMemcpyDeviceToHost), "bits");
  unsigned long long cnt[2];
  check(cudaMemcpy(cnt, d_cnt.p, sizeof(cnt), cudaMemcpyDeviceToHost), "counters");
  st.rays_traced = cnt[0];
  st.rays_skipped_hemisphere = cnt[1];
  return st;
}

}  // namespace sdprt
