cmake_minimum_required(VERSION 3.18...3.31)
project(sdprt LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

# The shared host-device code must compute the same bits on every backend:
# no fast-math and no contraction of a*b+c into fma, on the CPU and on the GPU.
set(SDPRT_CPU_SOURCES
  cuda_ext/cpu/ao_cpu.cpp
  cuda_ext/cpu/beam_cpu.cpp
  cuda_ext/cpu/bindings.cpp
  cuda_ext/cpu/grid_cpu.cpp
  cuda_ext/cpu/memory_cpu.cpp
  cuda_ext/cpu/normals_cpu.cpp
  cuda_ext/cpu/order_cpu.cpp
  cuda_ext/cpu/retrace_rule_cpu.cpp
  cuda_ext/cpu/sweep_cpu.cpp
  cuda_ext/cpu/trace_cpu.cpp
)

option(SDPRT_CUDA "Compile the CUDA backend when nvcc is found" ON)
# A test build: the CUDA backend's own files compiled by g++ against an emulated device
# (cuda_ext/emu), so that its kernels and host code run in the tests on a machine without a GPU.
option(SDPRT_CUDA_EMU "Run the CUDA backend on an emulated device on the host (tests only)" OFF)
set(SDPRT_HAVE_CUDA OFF)
if(SDPRT_CUDA AND NOT SDPRT_CUDA_EMU)
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
      set(CMAKE_CUDA_ARCHITECTURES 75 80 86 89 90)
    endif()
    enable_language(CUDA)
    find_package(CUDAToolkit REQUIRED)
    set(SDPRT_HAVE_CUDA ON)
  endif()
endif()

if(SDPRT_CUDA_EMU)
  nanobind_add_module(_core NB_STATIC ${SDPRT_CPU_SOURCES} cuda_ext/emu/emu.cpp cuda_ext/emu/emu_checks.cpp
                      cuda_ext/emu/trace_emu.cpp cuda_ext/emu/retrace_emu.cpp)
  target_compile_definitions(_core PRIVATE SDPRT_CUDA_EMU=1)
  target_include_directories(_core BEFORE PRIVATE cuda_ext/emu/include)
elseif(SDPRT_HAVE_CUDA)
  nanobind_add_module(_core NB_STATIC ${SDPRT_CPU_SOURCES} cuda_ext/cuda/trace_cuda.cu cuda_ext/cuda/retrace_cuda.cu)
  target_compile_definitions(_core PRIVATE SDPRT_WITH_CUDA=1)
  set_target_properties(_core PROPERTIES CUDA_SEPARABLE_COMPILATION OFF)
  target_link_libraries(_core PRIVATE CUDA::cudart_static)
  target_compile_options(_core PRIVATE
    $<$<COMPILE_LANGUAGE:CUDA>:-fmad=false -ftz=false -prec-div=true -prec-sqrt=true --expt-relaxed-constexpr
                               -lineinfo -Xcompiler=-fPIC -Xcompiler=-ffp-contract=off>)
else()
  nanobind_add_module(_core NB_STATIC ${SDPRT_CPU_SOURCES} cuda_ext/cuda/stubs.cpp)
endif()
target_include_directories(_core PRIVATE cuda_ext/include)
target_link_libraries(_core PRIVATE OpenMP::OpenMP_CXX)
target_compile_options(_core PRIVATE
  $<$<COMPILE_LANGUAGE:CXX>:-ffp-contract=off -fno-fast-math -O3 -Wall>)
# A test build: the core under AddressSanitizer and UndefinedBehaviorSanitizer (float-to-int
# overflow included) with libstdc++'s checked containers, so that a read past an array or an
# undefined cast in the core ends the tests instead of passing unseen (.ci/run runs the boundary's
# tests on it). Python is not built with ASan, so its runtime must be loaded first:
# LD_PRELOAD="$(g++ -print-file-name=libasan.so) $(g++ -print-file-name=libstdc++.so)"
# ASAN_OPTIONS=detect_leaks=0 (the interpreter's own allocations live until exit).
option(SDPRT_SANITIZE "Build the core with ASan and UBSan (tests only)" OFF)
if(SDPRT_SANITIZE)
  set(SDPRT_SANITIZE_FLAGS -fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=all
      -fno-omit-frame-pointer -g)
  target_compile_options(_core PRIVATE $<$<COMPILE_LANGUAGE:CXX>:${SDPRT_SANITIZE_FLAGS}>)
  target_compile_definitions(_core PRIVATE _GLIBCXX_ASSERTIONS)
  target_link_options(_core PRIVATE ${SDPRT_SANITIZE_FLAGS})
endif()
message(STATUS "sdprt: CUDA backend ${SDPRT_HAVE_CUDA}, emulated ${SDPRT_CUDA_EMU}, sanitized ${SDPRT_SANITIZE}")

install(TARGETS _core LIBRARY DESTINATION sdprt)
install(DIRECTORY shaders/ DESTINATION sdprt/shaders)
install(DIRECTORY designs/ DESTINATION sdprt/designs)
install(DIRECTORY scenes/ DESTINATION sdprt/scenes)
