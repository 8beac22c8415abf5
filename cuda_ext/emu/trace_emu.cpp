// cuda_ext/cuda/trace_cuda.cu as the emulated device runs it (include/sdprt_emu.h).
#include "../cuda/trace_cuda.cu"
