#include "retrace_rule_cpu.h"
#include "threads_cpu.h"

#include <omp.h>

#include <algorithm>

#include <sdprt/bits.h>
#include <sdprt/retrace.h>

namespace sdprt {

TraceStats retrace_rule_host(const HostGrid& grid, const Receivers& in, const uint8_t* moved, bool all_moved,
                             int64_t r0, int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed, int threads) {
  const int W = words_per_vertex(in.n_dirs);
  const GridView g = grid.view(), dirty = grid.dirty_view();
  const DirtySphere sphere = dirty_sphere(grid);
  const int nt = thread_count(threads);
  std::vector<std::vector<uint64_t>> changed_by_thread(nt);
  std::vector<TraceStats> stats(nt);
#pragma omp parallel num_threads(nt)
  {
    TraceStats& st = stats[omp_get_thread_num()];
    std::vector<uint64_t>& mine = changed_by_thread[omp_get_thread_num()];
#pragma omp for schedule(dynamic, 16)
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      const RetraceReceiver rc = retrace_receiver(sphere, in.pos + 3 * r, in.nrm + 3 * r, in.scale, in.tmax,
                                                  in.exclude ? in.exclude[r] : -1, all_moved || (moved && moved[r]));
      for (int w = 0; w < W; ++w) {
        const size_t at = (size_t)r * W + w;
        const uint32_t old = bits[at];
        uint32_t word = 0;
        for (int lane = 0; lane < 32; ++lane) {
          const int k = 32 * w + lane;
          RetraceRay ray{rc.full ? false : (bool)((old >> lane) & 1u), kRayPastEnd};
          if (k < in.n_dirs)
            ray = retrace_ray(g, dirty, sphere, rc, in.dirs + 3 * k, in.tmax,
                              !in.mask || get_bit(in.mask + (size_t)r * W, k), (old >> lane) & 1u);
          word |= (uint32_t)ray.bit << lane;
          switch (ray.kind) {
            case kRayMovedOnly: ++st.rays_moved_only; [[fallthrough]];
            case kRayTraced: ++st.rays_traced; break;
            case kRayHemisphere: ++st.rays_skipped_hemisphere; break;
            case kRayMask: ++st.rays_skipped_mask; break;
            case kRayClean: ++st.rays_skipped_clean; break;
            default: break;
          }
        }
        if (word != old) {
          bits[at] = word;
          ++st.words_changed;
          mine.push_back(at);
        }
      }
    }
  }
  TraceStats total;
  for (const TraceStats& st : stats) total.add(st);
  if (changed) {
    std::vector<uint64_t> all;
    for (auto& v : changed_by_thread) all.insert(all.end(), v.begin(), v.end());
    std::sort(all.begin(), all.end());
    changed->insert(changed->end(), all.begin(), all.end());
  }
  return total;
}

}  // namespace sdprt
