// The emulated device (include/sdprt_emu.h says why and what it checks): lanes as fibers, device
// memory in guarded mappings, the runtime's calls.
#include <signal.h>
#include <sys/mman.h>
#include <ucontext.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "cuda_runtime.h"

namespace sdprt_emu {

namespace {

// ---- errors: the first failure sticks, as a device context's does after a fault

std::mutex g_mutex;  // one emulated device: its calls one at a time
int g_error = 0;
std::string g_message;

// ---- device memory: each allocation a mapping of its own, ending at a guard page

struct Allocation {
  char* base;     // the mapping
  size_t mapped;  // its bytes, the guard page included
  char* p;        // what cudaMalloc returned
  size_t bytes;
  int id;
};
std::map<uintptr_t, Allocation> g_allocs;  // by p
int g_next_id = 0;
int g_open = 0;  // > 0 while the emulated device works: its memory readable and writable

size_t page() {
  static const size_t s = (size_t)sysconf(_SC_PAGESIZE);
  return s;
}

void protect_all(int prot) {
  for (auto& kv : g_allocs) {
    const Allocation& a = kv.second;
    mprotect(a.base, a.mapped - page(), prot);
  }
}

const Allocation* find(const void* q) {
  const uintptr_t u = (uintptr_t)q;
  auto it = g_allocs.upper_bound(u);
  if (it == g_allocs.begin()) return nullptr;
  --it;
  const Allocation& a = it->second;
  // the whole mapping: a fault in the slack before p or in the guard page is this allocation's
  if (u >= (uintptr_t)a.base && u < (uintptr_t)a.base + a.mapped) return &a;
  return nullptr;
}

struct sigaction g_old_segv;

// Names the allocation a fault hit before the process dies (the default action, re-raised).
void on_fault(int sig, siginfo_t* info, void* ctx) {
  const Allocation* a = find(info->si_addr);
  if (a) {
    char msg[256];
    const char* where = (char*)info->si_addr >= a->p + a->bytes ? "past the end of" : "";
    int n = snprintf(msg, sizeof msg,
                     "sdprt CUDA emulation: %s %sdevice allocation #%d (%zu bytes) at offset %td\n",
                     g_open ? "a kernel or copy touched memory" : "the host touched", *where ? "past the end of " : "",
                     a->id, a->bytes, (char*)info->si_addr - a->p);
    if (n > 0) (void)!write(2, msg, (size_t)n);
  }
  sigaction(sig, &g_old_segv, nullptr);
  (void)ctx;
}

void install_handler() {
  static bool done = false;
  if (done) return;
  done = true;
  struct sigaction sa;
  memset(&sa, 0, sizeof sa);
  sa.sa_sigaction = on_fault;
  sa.sa_flags = SA_SIGINFO | SA_ONSTACK;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGSEGV, &sa, &g_old_segv);
}

// ---- lanes as fibers

enum class State { Ready, AtWarpSync, AtBlockSync, Done };

// A fiber's saved context. On x86-64, a stack pointer and switch_to's few lines of assembly
// (glibc's swapcontext makes a system call for the signal mask at every switch, which made the
// emulation several times slower than the rays it runs); elsewhere, ucontext.
#if defined(__x86_64__)
struct Context {
  void* sp = nullptr;
};
extern "C" void sdprt_emu_switch(void** save_sp, void* load_sp);
// the callee-saved registers, MXCSR and the x87 control word; the caller's are saved by the ABI
asm(R"(
  .text
  .p2align 4
  .globl sdprt_emu_switch
  .type sdprt_emu_switch, @function
sdprt_emu_switch:
  pushq %rbp
  pushq %rbx
  pushq %r12
  pushq %r13
  pushq %r14
  pushq %r15
  subq $8, %rsp
  stmxcsr (%rsp)
  fnstcw 4(%rsp)
  movq %rsp, (%rdi)
  movq %rsi, %rsp
  ldmxcsr (%rsp)
  fldcw 4(%rsp)
  addq $8, %rsp
  popq %r15
  popq %r14
  popq %r13
  popq %r12
  popq %rbx
  popq %rbp
  ret
  .size sdprt_emu_switch, .-sdprt_emu_switch
)");
inline void switch_to(Context& from, Context& to) { sdprt_emu_switch(&from.sp, to.sp); }
// a stack whose first switch "returns" into entry, as if entry had been called
inline void make_context(Context& c, char* stack, size_t size, void (*entry)()) {
  uintptr_t top = ((uintptr_t)(stack + size)) & ~(uintptr_t)15;
  uint64_t* sp = (uint64_t*)top;
  *--sp = 0;                  // entry's return address: it never returns
  *--sp = (uint64_t)entry;    // where the switch's ret goes
  for (int i = 0; i < 6; ++i) *--sp = 0;  // rbp rbx r12 r13 r14 r15
  uint32_t mxcsr;
  uint16_t fpcw;
  asm volatile("stmxcsr %0" : "=m"(mxcsr));
  asm volatile("fnstcw %0" : "=m"(fpcw));
  --sp;
  memcpy(sp, &mxcsr, 4);
  memcpy((char*)sp + 4, &fpcw, 2);
  c.sp = sp;
}
#else
struct Context {
  ucontext_t uc;
};
inline void switch_to(Context& from, Context& to) { swapcontext(&from.uc, &to.uc); }
inline void make_context(Context& c, char* stack, size_t size, void (*entry)()) {
  getcontext(&c.uc);
  c.uc.uc_stack.ss_sp = stack;
  c.uc.uc_stack.ss_size = size;
  c.uc.uc_link = nullptr;
  makecontext(&c.uc, entry, 0);
}
#endif

struct Lane {
  Context ctx;
  State state;
  bool vote;
  unsigned result;
  LaneIndex idx;
};

constexpr size_t kStack = 256 * 1024;

struct Scheduler {
  Context main;
  std::vector<Lane> lanes;
  std::vector<char*> stacks;
  int now = -1;
  const std::function<void()>* body = nullptr;
  bool aborted = false;

  ~Scheduler() {
    for (char* s : stacks) munmap(s, kStack + page());
  }
  void ensure(size_t n) {
    if (lanes.size() < n) lanes.resize(n);
    while (stacks.size() < n) {
      void* m = mmap(nullptr, kStack + page(), PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
      if (m == MAP_FAILED) throw std::bad_alloc();
      mprotect(m, page(), PROT_NONE);  // a lane's stack overflow faults
      stacks.push_back((char*)m);
    }
  }
};

thread_local Scheduler* t_sched = nullptr;

}  // namespace
}  // namespace sdprt_emu

// the bounds of the section that holds every kernel's __shared__ arrays (cuda_runtime.h), from the
// linker; weak, so that a build whose kernels have none still links
extern "C" __attribute__((weak)) char __start_sdprt_emu_shared[];
extern "C" __attribute__((weak)) char __stop_sdprt_emu_shared[];

namespace sdprt_emu {
namespace {

// Shared memory at the start of a block: garbage, as device memory is at cudaMalloc (0xA5 bytes).
void poison_shared() {
  const uintptr_t a = (uintptr_t)__start_sdprt_emu_shared, b = (uintptr_t)__stop_sdprt_emu_shared;
  if (a && b > a) memset(__start_sdprt_emu_shared, 0xA5, (size_t)(b - a));
}
LaneIndex g_host_index{};  // what threadIdx reads outside a launch

[[noreturn]] void lane_entry() {
  Scheduler& s = *t_sched;
  (*s.body)();
  Lane& l = s.lanes[s.now];
  l.state = State::Done;
  switch_to(l.ctx, s.main);  // never resumed
  abort();
}

// Back to the scheduler, having set this lane's state.
void wait_here(State st) {
  Scheduler& s = *t_sched;
  Lane& l = s.lanes[s.now];
  l.state = st;
  switch_to(l.ctx, s.main);
}

// The order in which blocks run and a block's lanes are resumed. A GPU promises none, so a kernel
// whose results depend on it (a missing sync, a last writer that wins, an output placed by an
// atomic counter and read as if sorted) is wrong there; SDPRT_EMU_SCHEDULE runs the same launches
// in another order, for the tests to compare: "forward" (the default), "reverse", "shuffle:SEED".
struct Schedule {
  enum Kind { Forward, Reverse, Shuffle } kind = Forward;
  uint64_t seed = 0;
};

Schedule schedule_now() {
  Schedule s;
  const char* e = std::getenv("SDPRT_EMU_SCHEDULE");
  if (!e || !*e || std::strcmp(e, "forward") == 0) return s;
  if (std::strcmp(e, "reverse") == 0) {
    s.kind = Schedule::Reverse;
  } else if (std::strncmp(e, "shuffle:", 8) == 0) {
    s.kind = Schedule::Shuffle;
    s.seed = std::strtoull(e + 8, nullptr, 10);
  } else {
    fail(cudaErrorInvalidValue, std::string("SDPRT_EMU_SCHEDULE must be forward, reverse or shuffle:SEED, not '") + e +
                                    "'");
  }
  return s;
}

uint64_t splitmix64(uint64_t& x) {
  uint64_t z = (x += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// 0 .. n-1 in the schedule's order (a Fisher-Yates shuffle from `salt` for Shuffle)
void schedule_order(const Schedule& sc, uint64_t salt, std::vector<uint64_t>& out, uint64_t n) {
  out.resize(n);
  for (uint64_t i = 0; i < n; ++i) out[i] = sc.kind == Schedule::Reverse ? n - 1 - i : i;
  if (sc.kind == Schedule::Shuffle) {
    uint64_t x = sc.seed * 0x100000001B3ull ^ salt;
    for (uint64_t i = n; i > 1; --i) std::swap(out[i - 1], out[splitmix64(x) % i]);
  }
}

// Runs one block: every lane until it waits or ends (in `order`), then the syncs whose lanes have
// all come.
void run_block(Scheduler& s, size_t n, unsigned warps, const std::vector<uint64_t>& order) {
  for (;;) {
    for (size_t q = 0; q < n && !s.aborted; ++q) {
      const size_t i = (size_t)order[q];
      Lane& l = s.lanes[i];
      if (l.state != State::Ready) continue;
      s.now = (int)i;
      switch_to(s.main, l.ctx);
    }
    s.now = -1;
    if (s.aborted) return;
    bool any_waiting = false, released = false;
    for (unsigned w = 0; w < warps; ++w) {
      const size_t a = 32 * (size_t)w, b = std::min(n, a + 32);
      bool at_sync = false, done = false;
      unsigned votes = 0;
      for (size_t i = a; i < b; ++i) {
        if (s.lanes[i].state == State::AtWarpSync) at_sync = true, votes |= (unsigned)s.lanes[i].vote << (i - a);
        if (s.lanes[i].state == State::Done) done = true;
        if (s.lanes[i].state == State::AtBlockSync) any_waiting = true;
      }
      if (!at_sync) continue;
      any_waiting = true;
      bool all = true;
      for (size_t i = a; i < b; ++i) all = all && s.lanes[i].state == State::AtWarpSync;
      if (done) {
        fail(cudaErrorLaunchFailure,
             "a lane left its kernel while the rest of its warp waited at a full-mask __syncwarp or __ballot_sync "
             "(undefined on a GPU)");
        s.aborted = true;
        return;
      }
      if (!all) continue;  // the rest are at a block sync: a deadlock, found below
      for (size_t i = a; i < b; ++i) s.lanes[i].result = votes, s.lanes[i].state = State::Ready;
      released = true;
    }
    if (!any_waiting) return;  // every lane done
    if (released) continue;
    // block-wide: every lane not done waits at __syncthreads
    bool all_block = true, some = false;
    for (size_t i = 0; i < n; ++i) {
      if (s.lanes[i].state == State::AtBlockSync) some = true;
      else if (s.lanes[i].state != State::Done) all_block = false;
    }
    if (some && all_block) {
      for (size_t i = 0; i < n; ++i)
        if (s.lanes[i].state == State::AtBlockSync) s.lanes[i].state = State::Ready;
      continue;
    }
    fail(cudaErrorLaunchFailure, "the lanes of a block wait at syncs that none can pass (a deadlock on a GPU)");
    s.aborted = true;
    return;
  }
}

}  // namespace

const LaneIndex& current() {
  Scheduler* s = t_sched;
  if (s && s->now >= 0) return s->lanes[s->now].idx;
  return g_host_index;
}

int sticky_error() { return g_error; }
const char* error_message() { return g_message.c_str(); }

void fail(int code, const std::string& what) {
  if (g_error) return;
  g_error = code;
  g_message = what;
}

unsigned ballot(unsigned mask, bool pred) {
  if (!t_sched || t_sched->now < 0) {
    fail(cudaErrorLaunchFailure, "__ballot_sync outside a kernel");
    return 0;
  }
  if (mask != 0xffffffffu) fail(cudaErrorLaunchFailure, "the emulation supports full-mask __ballot_sync only");
  t_sched->lanes[t_sched->now].vote = pred;
  wait_here(State::AtWarpSync);
  return t_sched->lanes[t_sched->now].result;
}

void syncwarp(unsigned mask) { (void)ballot(mask, false); }

void syncthreads() {
  if (!t_sched || t_sched->now < 0) {
    fail(cudaErrorLaunchFailure, "__syncthreads outside a kernel");
    return;
  }
  wait_here(State::AtBlockSync);
}

void run_grid(dim3 grid, dim3 block, const std::function<void()>& body) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (g_error) return;  // a faulted context runs nothing more
  const uint64_t nb = (uint64_t)grid.x * grid.y * grid.z, nt = (uint64_t)block.x * block.y * block.z;
  if (nb == 0 || nt == 0 || nt > 1024 || grid.y > 65535 || grid.z > 65535 || block.z > 64 ||
      grid.x > 0x7fffffffu) {
    fail(cudaErrorInvalidConfiguration, "invalid configuration argument (launch of " + std::to_string(nb) +
                                            " blocks of " + std::to_string(nt) + " threads)");
    return;
  }
  const Schedule sc = schedule_now();
  if (g_error) return;
  // forward and reverse by arithmetic (a grid may have billions of blocks); a shuffle by a list
  std::vector<uint64_t> blocks, lanes;
  if (sc.kind == Schedule::Shuffle) schedule_order(sc, 0, blocks, nb);
  Scheduler s;
  Scheduler* prev = t_sched;
  t_sched = &s;
  s.ensure(nt);
  s.body = &body;
  ++g_open;
  if (g_open == 1) protect_all(PROT_READ | PROT_WRITE);
  const unsigned warps = (unsigned)((nt + 31) / 32);
  for (uint64_t q = 0; q < nb && !s.aborted; ++q) {
    const uint64_t b = sc.kind == Schedule::Forward ? q : sc.kind == Schedule::Reverse ? nb - 1 - q : blocks[q];
    const unsigned bx = (unsigned)(b % grid.x), by = (unsigned)(b / grid.x % grid.y),
                   bz = (unsigned)(b / ((uint64_t)grid.x * grid.y));
    for (uint64_t i = 0; i < nt; ++i) {
      Lane& l = s.lanes[i];
      l.idx.thread = uint3{(unsigned)(i % block.x), (unsigned)(i / block.x % block.y),
                           (unsigned)(i / ((uint64_t)block.x * block.y))};
      l.idx.block = uint3{bx, by, bz};
      l.idx.block_dim = block;
      l.idx.grid_dim = grid;
      l.state = State::Ready;
      make_context(l.ctx, s.stacks[i] + page(), kStack, lane_entry);
    }
    schedule_order(sc, b + 1, lanes, nt);
    poison_shared();
    run_block(s, (size_t)nt, warps, lanes);
  }
  if (--g_open == 0) protect_all(PROT_NONE);
  t_sched = prev;
}

// ---- device memory

void* device_alloc(size_t bytes) {
  install_handler();
  const size_t body = (bytes + page() - 1) / page() * page();
  const size_t mapped = body + page();  // + the guard page
  void* m = mmap(nullptr, mapped, PROT_NONE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
  if (m == MAP_FAILED) return nullptr;
  Allocation a;
  a.base = (char*)m;
  a.mapped = mapped;
  // the end as near the guard page as 16-byte alignment lets it be (cudaMalloc's alignment is
  // larger; nothing here needs more than 8)
  a.p = a.base + ((body - bytes) & ~(size_t)15);
  a.bytes = bytes;
  a.id = g_next_id++;
  // cudaMalloc's memory holds whatever was there: poisoned here, so that a kernel or copy that
  // reads what nothing wrote gets garbage (counts near 2.8e9, floats near -2.9e-16) and not the
  // zeros of a fresh mapping, which would hide it
  mprotect(a.base, body, PROT_READ | PROT_WRITE);
  memset(a.p, 0xA5, bytes);
  if (!g_open) mprotect(a.base, body, PROT_NONE);
  g_allocs[(uintptr_t)a.p] = a;
  return a.p;
}

void device_free(void* p) {
  auto it = g_allocs.find((uintptr_t)p);
  if (it == g_allocs.end()) {
    fail(cudaErrorInvalidValue, "cudaFree of a pointer cudaMalloc did not return");
    return;
  }
  munmap(it->second.base, it->second.mapped);
  g_allocs.erase(it);
}

bool in_device(const void* p, size_t n) {
  const Allocation* a = find(p);
  if (!a) return false;
  const char* c = (const char*)p;
  return c >= a->p && (size_t)(c - a->p) <= a->bytes && n <= a->bytes - (size_t)(c - a->p);
}

bool touches_device(const void* p) { return find(p) != nullptr; }

DeviceOpen::DeviceOpen() {
  if (g_open++ == 0) protect_all(PROT_READ | PROT_WRITE);
}
DeviceOpen::~DeviceOpen() {
  if (--g_open == 0) protect_all(PROT_NONE);
}

void require_kernel_pointer(const void* p, int index, const std::string& field) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (!p || touches_device(p)) return;
  fail(cudaErrorIllegalAddress, "an illegal memory access was encountered (the kernel's parameter " +
                                    std::to_string(index) + (field.empty() ? "" : " (its field " + field + ")") +
                                    " is not device memory: a host pointer?)");
}

int require_device(const void* p, size_t n, const char* what) {
  if (n == 0) return 0;
  if (in_device(p, n)) return 0;
  fail(cudaErrorIllegalAddress, std::string(what) + ": " + std::to_string(n) + " bytes that are not inside one device "
                                    "allocation (an illegal address on a GPU)");
  return cudaErrorIllegalAddress;
}

}  // namespace sdprt_emu

// ---- the runtime's calls

using namespace sdprt_emu;

struct sdprt_emu_event {
  std::chrono::steady_clock::time_point t;
};

namespace {
cudaError_t sticky() { return (cudaError_t)sticky_error(); }
cudaError_t failed(cudaError_t e, const std::string& what) {
  fail(e, what);
  return sticky();
}
}  // namespace

cudaError_t cudaGetDeviceCount(int* n) {
  *n = 1;
  return cudaSuccess;
}

cudaError_t cudaGetDeviceProperties(cudaDeviceProp* p, int device) {
  if (device != 0) return cudaErrorInvalidValue;
  memset(p, 0, sizeof *p);
  snprintf(p->name, sizeof p->name, "host emulation (SDPRT_CUDA_EMU build)");
  p->totalGlobalMem = (size_t)1 << 34;
  p->major = 9;
  return cudaSuccess;
}

cudaError_t cudaGetLastError() { return sticky(); }  // sticky: the context stays faulted
cudaError_t cudaPeekAtLastError() { return sticky(); }

const char* cudaGetErrorString(cudaError_t e) {
  if (e == cudaSuccess) return "no error";
  if (e == (cudaError_t)sticky_error()) return error_message();
  switch (e) {
    case cudaErrorInvalidValue: return "invalid argument";
    case cudaErrorMemoryAllocation: return "out of memory";
    case cudaErrorInvalidConfiguration: return "invalid configuration argument";
    case cudaErrorIllegalAddress: return "an illegal memory access was encountered";
    case cudaErrorLaunchFailure: return "unspecified launch failure";
    default: return "unknown error";
  }
}

cudaError_t cudaDeviceSynchronize() { return sticky(); }

cudaError_t cudaMalloc(void** p, size_t bytes) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (sticky_error()) return sticky();
  *p = nullptr;
  if (bytes == 0) return cudaSuccess;
  *p = device_alloc(bytes);
  return *p ? cudaSuccess : cudaErrorMemoryAllocation;  // not sticky on a GPU either
}

cudaError_t cudaFree(void* p) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (!p) return sticky();
  device_free(p);
  return sticky();
}

cudaError_t cudaMemcpy(void* dst, const void* src, size_t bytes, cudaMemcpyKind kind) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (sticky_error()) return sticky();
  if (bytes == 0) return cudaSuccess;
  const bool dd = kind == cudaMemcpyHostToDevice || kind == cudaMemcpyDeviceToDevice;
  const bool sd = kind == cudaMemcpyDeviceToHost || kind == cudaMemcpyDeviceToDevice;
  if (kind < cudaMemcpyHostToHost || kind > cudaMemcpyDeviceToDevice) return failed(cudaErrorInvalidValue, "cudaMemcpy: bad kind");
  if (dd ? !in_device(dst, bytes) : touches_device(dst))
    return failed(cudaErrorInvalidValue, std::string("cudaMemcpy: the destination of ") + std::to_string(bytes) +
                                             " bytes is " + (dd ? "not inside one device allocation" : "device memory") +
                                             ", against the copy's kind");
  if (sd ? !in_device(src, bytes) : touches_device(src))
    return failed(cudaErrorInvalidValue, std::string("cudaMemcpy: the source of ") + std::to_string(bytes) +
                                             " bytes is " + (sd ? "not inside one device allocation" : "device memory") +
                                             ", against the copy's kind");
  DeviceOpen open;
  memmove(dst, src, bytes);
  return cudaSuccess;
}

cudaError_t cudaMemset(void* p, int value, size_t bytes) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (sticky_error()) return sticky();
  if (bytes == 0) return cudaSuccess;
  if (!in_device(p, bytes))
    return failed(cudaErrorInvalidValue, "cudaMemset: " + std::to_string(bytes) + " bytes not inside one device allocation");
  DeviceOpen open;
  memset(p, value, bytes);
  return cudaSuccess;
}

cudaError_t cudaEventCreate(cudaEvent_t* e) {
  *e = new sdprt_emu_event{std::chrono::steady_clock::now()};
  return cudaSuccess;
}
cudaError_t cudaEventDestroy(cudaEvent_t e) {
  delete e;
  return cudaSuccess;
}
cudaError_t cudaEventRecord(cudaEvent_t e, cudaStream_t) {
  e->t = std::chrono::steady_clock::now();  // launches finish before they return: now is when
  return sticky();
}
cudaError_t cudaEventSynchronize(cudaEvent_t) { return sticky(); }
cudaError_t cudaEventElapsedTime(float* ms, cudaEvent_t a, cudaEvent_t b) {
  *ms = std::chrono::duration<float, std::milli>(b->t - a->t).count();
  return sticky();
}

namespace sdprt_emu {
// for the emulator's own checks (emu_checks.cpp): a fresh context after a deliberate failure
void reset_for_checks() {
  g_error = 0;
  g_message.clear();
}
}  // namespace sdprt_emu
