// cuda_ext/cuda/retrace_cuda.cu as the emulated device runs it (include/sdprt_emu.h).
#include "../cuda/retrace_cuda.cu"
