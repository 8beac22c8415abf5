// The incremental trace of a dynamic scene on the device (cuda_api.h says what it promises). One
// warp per (receiver, word), as in trace_cuda.cu; each lane decides its ray by the shared rule of
// include/sdprt/retrace.h (blocked_by_moved over the dirty set, occluded_grid over the whole grid),
// which cpu/retrace_rule_cpu.cpp runs ray by ray on the host, so that it is tested without a device.
#include <cuda_runtime.h>

#include <algorithm>
#include <cstring>
#include <memory>
#include <mutex>
#include <numeric>
#include <stdexcept>
#include <vector>

#include <sdprt/bits.h>
#include <sdprt/retrace.h>

#include "cuda_api.h"
#include "device.cuh"

namespace sdprt {

namespace {

// rows at[i] of `row` elements each, from val, into out (a receiver array's changed rows, the
// moved triangles' corners, the distance field's rewritten bricks)
template <class I, class T>
__global__ void scatter_rows(const I* at, const T* val, int64_t n, int row, T* out) {
  const int64_t i = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (i >= n) return;
  for (int q = 0; q < row; ++q) out[(int64_t)at[i] * row + q] = val[i * row + q];
}

unsigned blocks_of(int64_t n, int b) { return (unsigned)((n + b - 1) / b); }

template <class I, class T>
void launch_scatter_rows(const I* at, const T* val, int64_t n, int row, T* out) {
  if (n == 0) return;
  void (*k)(const I*, const T*, int64_t, int, T*) = scatter_rows<I, T>;  // (a template's comma in a macro)
  SDPRT_LAUNCH(k, blocks_of(n, 256), 256)(at, val, n, row, out);
}

// One array of a call site's receivers as the device holds it, with the host's copy of what it
// holds: a call sends the rows that differ from that copy (with their indices), or the whole array
// where a quarter of the rows or more do, or where its size changed. The copy is exact (bytes, so
// -0 and NaN count as they are): what the device computes from it is what it would compute from
// the caller's array sent whole.
template <class T, int ROW>
struct Held {
  DeviceBuffer<T> dev;
  std::vector<T> host;  // what dev holds, while `held`
  bool held = false;

  // dev := src[0, n), n a multiple of ROW (src null: nothing held); returns the bytes sent. stage:
  // the set's staging buffer for the rows' indices and values.
  uint64_t sync(const T* src, size_t n, DeviceBuffer<unsigned char>& stage) {
    if (!src || n == 0) {
      held = false;
      host.clear();
      return 0;
    }
    if (held && host.size() == n && std::memcmp(src, host.data(), n * sizeof(T)) == 0) return 0;
    const size_t rows = n / ROW;
    std::vector<int64_t> at;
    if (held && host.size() == n) {
      for (size_t i = 0; i < rows && at.size() < rows / 4; ++i)
        if (std::memcmp(src + i * ROW, host.data() + i * ROW, ROW * sizeof(T)) != 0) at.push_back((int64_t)i);
    }
    held = false;  // until the device has it: a copy that fails leaves nothing held
    if (at.empty() || at.size() >= rows / 4) {
      dev.upload(src, n);
      host.assign(src, src + n);
      held = true;
      return n * sizeof(T);
    }
    const size_t m = at.size(), idx_bytes = m * sizeof(int64_t), val_bytes = m * ROW * sizeof(T);
    std::vector<T> val(m * ROW);
    for (size_t j = 0; j < m; ++j) {
      std::memcpy(val.data() + j * ROW, src + at[j] * ROW, ROW * sizeof(T));
      std::memcpy(host.data() + at[j] * ROW, src + at[j] * ROW, ROW * sizeof(T));
    }
    if (stage.n < idx_bytes + val_bytes) stage.alloc(2 * (idx_bytes + val_bytes));
    int64_t* d_at = reinterpret_cast<int64_t*>(stage.p);
    T* d_val = reinterpret_cast<T*>(stage.p + idx_bytes);  // idx_bytes is a multiple of 8
    check(cudaMemcpy(d_at, at.data(), idx_bytes, cudaMemcpyHostToDevice), "upload rows");
    check(cudaMemcpy(d_val, val.data(), val_bytes, cudaMemcpyHostToDevice), "upload rows");
    launch_scatter_rows(d_at, d_val, (int64_t)m, ROW, dev.p);
    check(cudaGetLastError(), "scatter rows");
    held = true;
    return idx_bytes + val_bytes;
  }
  const T* ptr() const { return held ? dev.p : nullptr; }
};

// What the device holds for one call site: its receivers' inputs and bits, and the buffers every
// retrace of it needs (kept, so that a step allocates nothing on the device).
struct ReceiverSet {
  const void* bits_at = nullptr;  // the call site: the host's bits array, and its shape
  size_t count = 0;
  int n_dirs = 0;
  uint64_t used = 0;  // when last used (the mirror's clock)
  Held<float, 3> pos;
  Held<double, 3> nrm, dirs;
  Held<int32_t, 1> exclude;
  Held<uint32_t, 1> mask, bits;
  Held<int64_t, 1> order;
  Held<uint8_t, 1> moved;
  DeviceBuffer<uint64_t> changed;
  DeviceBuffer<uint32_t> words;
  DeviceBuffer<unsigned long long> counters;
  DeviceBuffer<unsigned char> stage;
};

// The host grid's arrays on the device, and the two views of them, kept between retraces (in the
// grid's device_mirror) and brought up to date from the host's record of what its last update
// changed: the table slots it touched (their keys, starts and counts, and their lists in the pool),
// the corners of the triangles that moved, and the distance field where cells became occupied.
// The dirty set is small and made anew by every update: copied whole each time.
struct DeviceGridMirror {
  DeviceBuffer<uint64_t> keys, dirty_keys;
  DeviceBuffer<uint32_t> start, count, pool, dirty_start, dirty_count, dirty_pool;
  DeviceBuffer<float> tri;
  DeviceBuffer<int32_t> objects;
  DeviceBuffer<uint8_t> dist, dirty_dist;
  size_t n_pool = 0;  // entries of the pool in use (its buffer has room to grow)
  // apply()'s uploads of one update's changes, kept from update to update
  DeviceBuffer<int64_t> up_slots;
  DeviceBuffer<uint64_t> up_keys, up_from, up_bricks;
  DeviceBuffer<uint32_t> up_start, up_count, up_lists;
  DeviceBuffer<int32_t> up_tris;
  DeviceBuffer<float> up_corners;
  DeviceBuffer<uint8_t> up_field;
  CudaMirrorStats stats;
  GridView g{}, dirty{};
  std::mutex busy;  // one retrace at a time over one mirror (the caller has released the GIL)
  std::vector<std::unique_ptr<ReceiverSet>> sets;  // the kReceiverSets most recently used
  uint64_t clock = 0;

  void sync(const HostGrid& h);
  ReceiverSet& set_for(const void* bits, size_t count, int n_dirs);

 private:
  uint64_t bytes_ = 0;
  template <class T>
  void copy(DeviceBuffer<T>& b, const T* src, size_t n) {
    b.upload(src, n);
    bytes_ += n * sizeof(T);
  }
  void copy_pool(const GridArrays& a);
  void apply(const HostGrid& h, const GridArrays& a, const HostGrid::LastChange& c);
};

__global__ void scatter_slots(const int64_t* at, const uint64_t* key, const uint32_t* st, const uint32_t* ct,
                              int64_t n, uint64_t* keys, uint32_t* start, uint32_t* count) {
  const int64_t i = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (i >= n) return;
  keys[at[i]] = key[i];
  start[at[i]] = st[i];
  count[at[i]] = ct[i];
}

// slot i's list, val[from[i]] onwards, into the pool at its start
__global__ void scatter_lists(const uint32_t* st, const uint32_t* ct, const uint64_t* from, int64_t n,
                              const uint32_t* val, uint32_t* pool) {
  const int64_t i = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (i >= n) return;
  for (uint32_t k = 0; k < ct[i]; ++k) pool[(size_t)st[i] + k] = val[from[i] + k];
}


void DeviceGridMirror::copy_pool(const GridArrays& a) {
  // room to grow by half before the next reallocation (an update's lists that outgrow their
  // place move to the pool's end)
  pool.alloc(a.n_pool + a.n_pool / 2 + 1024);
  if (a.n_pool) check(cudaMemcpy(pool.p, a.pool, a.n_pool * sizeof(uint32_t), cudaMemcpyHostToDevice), "upload");
  bytes_ += a.n_pool * sizeof(uint32_t);
  n_pool = a.n_pool;
}

void DeviceGridMirror::apply(const HostGrid& h, const GridArrays& a, const HostGrid::LastChange& c) {
  const int B = 256;
  // the pool first: its buffer may have to grow (the old entries kept, device to device)
  if (a.n_pool > pool.n) {
    DeviceBuffer<uint32_t> grown(a.n_pool + a.n_pool / 2 + 1024);
    if (n_pool) check(cudaMemcpy(grown.p, pool.p, n_pool * sizeof(uint32_t), cudaMemcpyDeviceToDevice), "pool");
    pool.swap(grown);
    ++stats.pool_grown;
  }
  n_pool = a.n_pool;
  // the touched slots, and the lists they hold now (every entry of them, at its place in the pool)
  const size_t ns = c.n_slots;
  std::vector<uint64_t> key(ns);
  std::vector<uint32_t> st(ns), ct(ns);
  size_t n_entries = 0;
  for (size_t i = 0; i < ns; ++i) {
    const int64_t s = c.slots[i];
    key[i] = a.keys[s], st[i] = a.start[s], ct[i] = a.count[s];
    n_entries += ct[i];
  }
  // the lists back to back; slot i's begins at from[i] there
  std::vector<uint64_t> from(ns);
  std::vector<uint32_t> val(n_entries);
  for (size_t i = 0, j = 0; i < ns; ++i) {
    from[i] = j;
    std::copy(a.pool + st[i], a.pool + st[i] + ct[i], val.data() + j);
    j += ct[i];
  }
  if (ns) {
    copy(up_slots, c.slots, ns);
    copy(up_keys, key.data(), ns);
    copy(up_start, st.data(), ns);
    copy(up_count, ct.data(), ns);
    SDPRT_LAUNCH(scatter_slots, blocks_of((int64_t)ns, B), B)(up_slots.p, up_keys.p, up_start.p, up_count.p, (int64_t)ns,
                                                              keys.p, start.p, count.p);
    if (n_entries) {
      copy(up_from, from.data(), ns);
      copy(up_lists, val.data(), n_entries);
      SDPRT_LAUNCH(scatter_lists, blocks_of((int64_t)ns, B), B)(up_start.p, up_count.p, up_from.p, (int64_t)ns,
                                                                up_lists.p, pool.p);
    }
  }
  // the moved triangles' corners
  if (c.n_tris) {
    std::vector<float> corners(9 * c.n_tris);
    for (size_t i = 0; i < c.n_tris; ++i)
      std::copy(a.tri + 9 * (size_t)c.tris[i], a.tri + 9 * (size_t)c.tris[i] + 9, corners.data() + 9 * i);
    copy(up_tris, c.tris, c.n_tris);
    copy(up_corners, corners.data(), corners.size());
    launch_scatter_rows(up_tris.p, up_corners.p, (int64_t)c.n_tris, 9, tri.p);
  }
  // the distance field's bricks (4 x 4 x 4 cells, 64 bytes: field_index) that hold rewritten cells
  if (c.dist && a.dist) {
    const GridView hv = h.view();
    const int* dims = hv.odims;
    std::vector<uint64_t> brick_at;
    for (int bz = c.dist_lo[2] >> 2; bz <= c.dist_hi[2] >> 2; ++bz)
      for (int by = c.dist_lo[1] >> 2; by <= c.dist_hi[1] >> 2; ++by)
        for (int bx = c.dist_lo[0] >> 2; bx <= c.dist_hi[0] >> 2; ++bx)
          brick_at.push_back(field_index(4 * bx, 4 * by, 4 * bz, dims) / 64);
    std::vector<uint8_t> bytes(64 * brick_at.size());
    for (size_t i = 0; i < brick_at.size(); ++i) std::copy(a.dist + 64 * brick_at[i], a.dist + 64 * brick_at[i] + 64, bytes.data() + 64 * i);
    if (!brick_at.empty()) {
      copy(up_bricks, brick_at.data(), brick_at.size());
      copy(up_field, bytes.data(), bytes.size());
      launch_scatter_rows(up_bricks.p, up_field.p, (int64_t)brick_at.size(), 64, dist.p);
    }
  }
  check(cudaGetLastError(), "mirror update");
}

void DeviceGridMirror::sync(const HostGrid& h) {
  const GridArrays a = h.arrays();
  const HostGrid::LastChange c = h.last_change();
  bytes_ = 0;
  if (c.generation != stats.generation) {
    const uint64_t had = stats.generation;
    stats.generation = 0;  // until the copies are done: a copy that fails leaves a mirror of nothing
    // from the grid as it was just before its last update: that update's changes; else all
    if (had != 0 && c.generation == had + 1 && !c.all && keys.n == a.n_slots &&
        tri.n == a.n_tri_floats && dist.n == (a.dist ? a.n_dist : 0)) {
      apply(h, a, c);
      ++stats.incremental;
    } else {
      copy(keys, a.keys, a.n_slots);
      copy(start, a.start, a.n_slots);
      copy(count, a.count, a.n_slots);
      copy_pool(a);
      copy(tri, a.tri, a.n_tri_floats);
      if (a.tri_object) copy(objects, a.tri_object, a.n_objects);
      else objects.release();
      if (a.dist) copy(dist, a.dist, a.n_dist);
      else dist.release();
      ++stats.full_copies;
    }
    stats.generation = c.generation;
  }
  copy(dirty_keys, a.dirty_keys, a.n_dirty_slots);
  copy(dirty_start, a.dirty_start, a.n_dirty_slots);
  copy(dirty_count, a.dirty_count, a.n_dirty_slots);
  if (a.n_dirty_pool) copy(dirty_pool, a.dirty_pool, a.n_dirty_pool);
  else dirty_pool.clear();
  if (a.dirty_dist) copy(dirty_dist, a.dirty_dist, a.n_dirty_dist);
  else dirty_dist.clear();
  stats.bytes_last = bytes_;
  stats.bytes_total += bytes_;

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

DeviceGridMirror& mirror_of(const HostGrid& h) {
  static std::mutex making;  // two threads' first retraces of one grid make one mirror
  std::lock_guard<std::mutex> lock(making);
  std::shared_ptr<void>& m = h.device_mirror();
  if (!m) m = std::make_shared<DeviceGridMirror>();
  return *static_cast<DeviceGridMirror*>(m.get());
}

ReceiverSet& DeviceGridMirror::set_for(const void* bits_at, size_t count, int n_dirs) {
  ++clock;
  for (auto& s : sets)
    if (s->bits_at == bits_at && s->count == count && s->n_dirs == n_dirs) {
      s->used = clock;
      return *s;
    }
  if ((int)sets.size() >= kReceiverSets) {  // the least recently used makes room
    auto lru = std::min_element(sets.begin(), sets.end(), [](const auto& a, const auto& b) { return a->used < b->used; });
    sets.erase(lru);
  }
  sets.push_back(std::make_unique<ReceiverSet>());
  ReceiverSet& s = *sets.back();
  s.bits_at = bits_at;
  s.count = count;
  s.n_dirs = n_dirs;
  s.used = clock;
  return s;
}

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

#if defined(SDPRT_CUDA_EMU)
// what the emulated device checks at each launch given a RetraceArgs: every pointer of it
std::vector<std::pair<std::string, const void*>> emu_pointers(const RetraceArgs& a) {
  std::vector<std::pair<std::string, const void*>> v = {
      {"pos", a.pos},     {"nrm", a.nrm},     {"dirs", a.dirs},       {"exclude", a.exclude},
      {"mask", a.mask},   {"order", a.order}, {"moved", a.moved},     {"bits", a.bits},
      {"changed", a.changed}, {"counters", a.counters}};
  for (const auto& f : emu_pointers(a.g)) v.emplace_back("g." + f.first, f.second);
  for (const auto& f : emu_pointers(a.dirty)) v.emplace_back("dirty." + f.first, f.second);
  return v;
}
#endif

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

CudaMirrorStats cuda_mirror_stats(const HostGrid& grid) {
  const std::shared_ptr<void>& m = grid.device_mirror();
  return m ? static_cast<const DeviceGridMirror*>(m.get())->stats : CudaMirrorStats{};
}

TraceStats cuda_retrace(const HostGrid& grid, const Receivers& in, const uint8_t* moved, bool all_moved,
                        int64_t r0, int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed) {
  const CudaInfo info = cuda_info();
  if (!info.available) throw std::runtime_error("CUDA backend cannot run: " + info.reason);
  TraceStats st;
  const int W = words_per_vertex(in.n_dirs);
  const size_t R = (size_t)in.count;
  if (r1 <= r0) return st;
  DeviceGridMirror& m = mirror_of(grid);
  std::lock_guard<std::mutex> lock(m.busy);
  const uint64_t allocations_before = t_device_allocations;
  m.sync(grid);
  // the receivers' side: only what differs from what the device holds for this call site
  ReceiverSet& rs = m.set_for(bits, R, in.n_dirs);
  uint64_t sent = 0;
  sent += rs.pos.sync(in.pos, 3 * R, rs.stage);
  sent += rs.nrm.sync(in.nrm, 3 * R, rs.stage);
  sent += rs.dirs.sync(in.dirs, 3 * (size_t)in.n_dirs, rs.stage);
  sent += rs.exclude.sync(in.exclude, R, rs.stage);
  sent += rs.mask.sync(in.mask, R * W, rs.stage);
  sent += rs.order.sync(in.order, R, rs.stage);
  sent += rs.moved.sync(moved && !all_moved ? moved : nullptr, R, rs.stage);
  // the old words: what a skipped ray keeps, and what "changed" means
  const uint64_t sent_bits = rs.bits.sync(bits, R * W, rs.stage);
  m.stats.receiver_sets = m.sets.size();
  m.stats.inputs_bytes_last = sent;
  m.stats.bits_bytes_last = sent_bits;
  m.stats.inputs_bytes_total += sent;
  m.stats.bits_bytes_total += sent_bits;
  if (rs.changed.n < (size_t)(r1 - r0) * W) rs.changed.alloc((size_t)(r1 - r0) * W);
  if (rs.counters.n < kChanged + 1) rs.counters.alloc(kChanged + 1);
  check(cudaMemset(rs.counters.p, 0, (kChanged + 1) * sizeof(unsigned long long)), "memset");
  // the kernel writes the device's words in place: until the changed ones are back on the host,
  // the set's copy of them is not what the device holds
  rs.bits.held = false;

  RetraceArgs a;
  a.g = m.g;
  a.dirty = m.dirty;
  a.sphere = dirty_sphere(grid);
  a.pos = rs.pos.ptr();
  a.nrm = rs.nrm.ptr();
  a.dirs = rs.dirs.ptr();
  a.n_dirs = in.n_dirs;
  a.tmax = in.tmax;
  a.scale = in.scale;
  a.exclude = rs.exclude.ptr();
  a.mask = rs.mask.ptr();
  a.order = rs.order.ptr();
  a.moved = rs.moved.ptr();
  a.all_moved = all_moved;
  a.bits = rs.bits.dev.p;
  a.changed = rs.changed.p;
  a.counters = rs.counters.p;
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
  check(cudaMemcpy(cnt, rs.counters.p, sizeof(cnt), cudaMemcpyDeviceToHost), "counters");
  st.rays_traced = cnt[kRayTraced];
  st.rays_skipped_hemisphere = cnt[kRayHemisphere];
  st.rays_skipped_mask = cnt[kRayMask];
  st.rays_skipped_clean = cnt[kRayClean];
  st.rays_moved_only = cnt[kRayMovedOnly];
  st.words_changed = cnt[kChanged];
  // only the changed words come back
  const int64_t nc = (int64_t)cnt[kChanged];
  std::vector<uint64_t> at(nc);
  if (nc > 0) {
    std::vector<uint32_t> val(nc);
    if (rs.words.n < (size_t)nc) rs.words.alloc((size_t)nc + (size_t)nc / 2);
    SDPRT_LAUNCH(gather_words, (unsigned)((nc + B - 1) / B), B)(rs.bits.dev.p, rs.changed.p, nc, rs.words.p);
    check(cudaGetLastError(), "gather launch");
    check(cudaMemcpy(at.data(), rs.changed.p, nc * sizeof(uint64_t), cudaMemcpyDeviceToHost), "changed");
    check(cudaMemcpy(val.data(), rs.words.p, nc * sizeof(uint32_t), cudaMemcpyDeviceToHost), "words");
    for (int64_t j = 0; j < nc; ++j) bits[at[j]] = rs.bits.host[at[j]] = val[j];
  }
  rs.bits.held = true;  // the caller's bits, the device's and the set's copy agree again
  if (changed && nc > 0) {
    std::sort(at.begin(), at.end());
    changed->insert(changed->end(), at.begin(), at.end());
  }
  m.stats.allocations_last = t_device_allocations - allocations_before;
  m.stats.allocations_total += m.stats.allocations_last;
  return st;
}

}  // namespace sdprt
