#include "memory_cpu.h"

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

namespace sdprt {

namespace {

std::string fmt_bytes(double b) {
  const char* unit[] = {"bytes", "KB", "MB", "GB", "TB"};
  int u = 0;
  while (b >= 1024.0 && u < 4) b /= 1024.0, ++u;
  char s[48];
  std::snprintf(s, sizeof s, u ? "%.1f %s" : "%.0f %s", b, unit[u]);
  return s;
}

}  // namespace

uint64_t memory_available() {
  if (const char* env = std::getenv("SDPRT_MEMORY_LIMIT"); env && *env) {
    char* end = nullptr;
    const double v = std::strtod(env, &end);
    double scale = 1.0;
    if (end && (*end == 'K' || *end == 'k')) scale = 1024.0;
    else if (end && (*end == 'M' || *end == 'm')) scale = 1024.0 * 1024.0;
    else if (end && (*end == 'G' || *end == 'g')) scale = 1024.0 * 1024.0 * 1024.0;
    else if (end && *end)
      throw std::invalid_argument(std::string("SDPRT_MEMORY_LIMIT=") + env +
                                  " is not a size (bytes, or a number with K, M or G)");
    if (!(v >= 0.0)) throw std::invalid_argument(std::string("SDPRT_MEMORY_LIMIT=") + env + " is negative");
    const double bytes = v * scale;
    return bytes >= 1.8e19 ? UINT64_MAX : (uint64_t)bytes;  // (a double past 2^64 has no uint64_t)
  }
  if (FILE* f = std::fopen("/proc/meminfo", "r")) {
    char line[256];
    unsigned long long kb = 0;
    bool found = false;
    while (std::fgets(line, sizeof line, f))
      if (std::sscanf(line, "MemAvailable: %llu kB", &kb) == 1) {
        found = true;
        break;
      }
    std::fclose(f);
    if (found) return (uint64_t)kb * 1024u;
  }
  return UINT64_MAX;
}

std::string memory_refusal(uint64_t bytes, uint64_t avail, const std::string& what, const std::string& remedy) {
  if (bytes <= avail) return "";
  return what + " would need about " + fmt_bytes((double)bytes) + ", more than the " + fmt_bytes((double)avail) +
         " of memory available" + (std::getenv("SDPRT_MEMORY_LIMIT") ? " (SDPRT_MEMORY_LIMIT)" : "") + "; " + remedy;
}

void require_memory(uint64_t bytes, const std::string& what, const std::string& remedy) {
  const std::string why = memory_refusal(bytes, memory_available(), what, remedy);
  if (!why.empty()) throw std::invalid_argument(why);
}

}  // namespace sdprt
