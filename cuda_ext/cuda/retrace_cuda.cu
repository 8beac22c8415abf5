// The incremental trace of a dynamic scene on the device (cuda_api.h says what it promises). One
// warp per (receiver, word), as in trace_cuda.cu; each lane decides its ray by the shared rule of
// include/sdprt/retrace.h (blocked_by_moved over the dirty set, occluded_grid over the whole grid),
// which cpu/retrace_rule_cpu.cpp runs ray by ray on the host, so that it is tested without a device.
#include <cuda_runtime.h>

#include <algorithm>
#include <numeric>
#include <stdexcept>
#include <vector>

#include <sdprt/bits.h>
#include <sdprt/retrace.h>

#include "cuda_api.h"
#include "device.cuh"

namespace sdprt {

namespace {

// The host grid's arrays on the device, and the two views of them.
struct DeviceGridMirror {
  DeviceBuffer<uint64_t> keys, dirty_keys;
  DeviceBuffer<uint32_t> start, count, pool, dirty_start, dirty_count, dirty_pool;
  DeviceBuffer<float> tri;
  DeviceBuffer<int32_t> objects;
  DeviceBuffer<uint8_t> dist, dirty_dist;
  GridView g{}, dirty{};

  explicit DeviceGridMirror(const HostGrid& h) {
    const GridArrays a = h.arrays();
    keys.upload(a.keys, a.n_slots);
    start.upload(a.start, a.n_slots);
    count.upload(a.count, a.n_slots);
    pool.upload(a.pool, a.n_pool);
    tri.upload(a.tri, a.n_tri_floats);
    if (a.tri_object) objects.upload(a.tri_object, a.n_objects);
    if (a.dist) dist.upload(a.dist, a.n_dist);
    dirty_keys.upload(a.dirty_keys, a.n_dirty_slots);
    dirty_start.upload(a.dirty_start, a.n_dirty_slots);
    dirty_count.upload(a.dirty_count, a.n_dirty_slots);
    if (a.n_dirty_pool) dirty_pool.upload(a.dirty_pool, a.n_dirty_pool);
    if (a.dirty_dist) dirty_dist.upload(a.dirty_dist, a.n_dirty_dist);
    g = h.view();
    g.keys = keys.p;
    g.start = start.p;
    g.count = count.p;
    g.tri_index = pool.p;
    g.tri = tri.p;
    g.tri_object = a.tri_object ? objects.p : nullptr;
    g.dist = a.dist ? dist.p : nullptr;
    dirty = h.dirty_view();
    dirty.keys = dirty_keys.p;
    dirty.start = dirty_start.p;
    dirty.count = dirty_count.p;
    dirty.tri_index = a.n_dirty_pool ? dirty_pool.p : nullptr;
    dirty.tri = tri.p;
    dirty.tri_object = g.tri_object;
    dirty.dist = a.dirty_dist ? dirty_dist.p : nullptr;
  }
};

struct RetraceArgs {
  GridView g, dirty;
  DirtySphere sphere;
  const float* pos;
  const double* nrm;
  const double* dirs;
  int n_dirs;
  int64_t r0, r1;
  float tmax, scale;
  const int32_t* exclude;
  const uint32_t* mask;
  const int64_t* order;
  const uint8_t* moved;
  bool all_moved;
  uint32_t* bits;
  uint64_t* changed;
  unsigned long long* counters;  // kRayKinds of them, then the changed words
};

constexpr int kChanged = kRayKinds;

__global__ void retrace_words(RetraceArgs a) {
  const int W = words_per_vertex(a.n_dirs);
  const int64_t warp = (blockIdx.x * (int64_t)blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x & 31;
  const int64_t i = a.r0 + warp / W;
  const int w = (int)(warp % W);
  if (i >= a.r1) return;  // whole warps leave together: warp-uniform
  const int64_t r = a.order ? a.order[i] : i;
  const RetraceReceiver rc = retrace_receiver(a.sphere, a.pos + 3 * r, a.nrm + 3 * r, a.scale, a.tmax,
                                              a.exclude ? a.exclude[r] : -1, a.all_moved || (a.moved && a.moved[r]));
  const size_t word_at = (size_t)r * W + w;
  const uint32_t old = a.bits[word_at];
  const int k = 32 * w + lane;
  RetraceRay ray{rc.full ? false : (bool)((old >> lane) & 1u), kRayPastEnd};
  if (k < a.n_dirs)
    ray = retrace_ray(a.g, a.dirty, a.sphere, rc, a.dirs + 3 * k, a.tmax,
                      !a.mask || get_bit(a.mask + (size_t)r * W, k), (old >> lane) & 1u);
  const uint32_t word = __ballot_sync(0xffffffffu, ray.bit);
  const uint32_t traced = __ballot_sync(0xffffffffu, ray.kind == kRayTraced || ray.kind == kRayMovedOnly);
  const uint32_t moved_only = __ballot_sync(0xffffffffu, ray.kind == kRayMovedOnly);
  const uint32_t hemi = __ballot_sync(0xffffffffu, ray.kind == kRayHemisphere);
  const uint32_t masked = __ballot_sync(0xffffffffu, ray.kind == kRayMask);
  const uint32_t clean = __ballot_sync(0xffffffffu, ray.kind == kRayClean);
  if (lane == 0) {
    atomicAdd(&a.counters[kRayTraced], (unsigned long long)__popc(traced));
    atomicAdd(&a.counters[kRayHemisphere], (unsigned long long)__popc(hemi));
    atomicAdd(&a.counters[kRayMask], (unsigned long long)__popc(masked));
    atomicAdd(&a.counters[kRayClean], (unsigned long long)__popc(clean));
    atomicAdd(&a.counters[kRayMovedOnly], (unsigned long long)__popc(moved_only));
    if (word != old) {
      a.bits[word_at] = word;
      const unsigned long long j = atomicAdd(&a.counters[kChanged], 1ull);
      a.changed[j] = word_at;
    }
  }
}

__global__ void gather_words(const uint32_t* bits, const uint64_t* at, int64_t n, uint32_t* out) {
  const int64_t j = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (j < n) out[j] = bits[at[j]];
}

}  // namespace

TraceStats cuda_retrace(const HostGrid& grid, const Receivers& in, const uint8_t* moved, bool all_moved,
                        int64_t r0, int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed) {
  const CudaInfo info = cuda_info();
  if (!info.available) throw std::runtime_error("CUDA backend cannot run: " + info.reason);
  TraceStats st;
  const int W = words_per_vertex(in.n_dirs);
  const size_t R = (size_t)in.count;
  if (r1 <= r0) return st;
  DeviceGridMirror m(grid);
  DeviceBuffer<float> d_pos;
  DeviceBuffer<double> d_nrm, d_dirs;
  DeviceBuffer<int32_t> d_exclude;
  DeviceBuffer<uint32_t> d_mask, d_bits;
  DeviceBuffer<int64_t> d_order;
  DeviceBuffer<uint8_t> d_moved;
  d_pos.upload(in.pos, 3 * R);
  d_nrm.upload(in.nrm, 3 * R);
  d_dirs.upload(in.dirs, 3 * (size_t)in.n_dirs);
  if (in.exclude) d_exclude.upload(in.exclude, R);
  if (in.mask) d_mask.upload(in.mask, R * W);
  if (in.order) d_order.upload(in.order, R);
  if (moved && !all_moved) d_moved.upload(moved, R);
  d_bits.upload(bits, R * W);  // the old words: what a skipped ray keeps, and what "changed" means
  DeviceBuffer<uint64_t> d_changed((size_t)(r1 - r0) * W);
  DeviceBuffer<unsigned long long> d_cnt(kChanged + 1);
  check(cudaMemset(d_cnt.p, 0, (kChanged + 1) * sizeof(unsigned long long)), "memset");

  RetraceArgs a;
  a.g = m.g;
  a.dirty = m.dirty;
  a.sphere = dirty_sphere(grid);
  a.pos = d_pos.p;
  a.nrm = d_nrm.p;
  a.dirs = d_dirs.p;
  a.n_dirs = in.n_dirs;
  a.tmax = in.tmax;
  a.scale = in.scale;
  a.exclude = in.exclude ? d_exclude.p : nullptr;
  a.mask = in.mask ? d_mask.p : nullptr;
  a.order = in.order ? d_order.p : nullptr;
  a.moved = (moved && !all_moved) ? d_moved.p : nullptr;
  a.all_moved = all_moved;
  a.bits = d_bits.p;
  a.changed = d_changed.p;
  a.counters = d_cnt.p;
  // bounded launches, about 2^22 rays each, as in cuda_bake
  const int B = 256;
  const int64_t per_launch = std::max<int64_t>(1, (int64_t)(1 << 22) / (32 * W));
  for (int64_t q0 = r0; q0 < r1; q0 += per_launch) {
    a.r0 = q0;
    a.r1 = std::min(r1, q0 + per_launch);
    const int64_t threads = (a.r1 - a.r0) * W * 32;
    SDPRT_LAUNCH(retrace_words, (unsigned)((threads + B - 1) / B), B)(a);
    check(cudaGetLastError(), "retrace launch");
    check(cudaDeviceSynchronize(), "retrace");
  }
  unsigned long long cnt[kChanged + 1];
  check(cudaMemcpy(cnt, d_cnt.p, sizeof(cnt), cudaMemcpyDeviceToHost), "counters");
  st.rays_traced = cnt[kRayTraced];
  st.rays_skipped_hemisphere = cnt[kRayHemisphere];
  st.rays_skipped_mask = cnt[kRayMask];
  st.rays_skipped_clean = cnt[kRayClean];
  st.rays_moved_only = cnt[kRayMovedOnly];
  st.words_changed = cnt[kChanged];
  // only the changed words come back
  const int64_t nc = (int64_t)cnt[kChanged];
  if (nc > 0) {
    std::vector<uint64_t> at(nc);
    std::vector<uint32_t> val(nc);
    DeviceBuffer<uint32_t> d_val(nc);
    SDPRT_LAUNCH(gather_words, (unsigned)((nc + B - 1) / B), B)(d_bits.p, d_changed.p, nc, d_val.p);
    check(cudaGetLastError(), "gather launch");
    check(cudaMemcpy(at.data(), d_changed.p, nc * sizeof(uint64_t), cudaMemcpyDeviceToHost), "changed");
    check(cudaMemcpy(val.data(), d_val.p, nc * sizeof(uint32_t), cudaMemcpyDeviceToHost), "words");
    for (int64_t j = 0; j < nc; ++j) bits[at[j]] = val[j];
    if (changed) {
      std::sort(at.begin(), at.end());
      changed->insert(changed->end(), at.begin(), at.end());
    }
  }
  return st;
}

}  // namespace sdprt
