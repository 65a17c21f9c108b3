cmake_minimum_required(VERSION 3.25)
# C is enabled because ITK's configuration probes HDF5 with the C compiler.
project(angiomesh VERSION 0.1.0 LANGUAGES C CXX)

if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  set(ANGIOMESH_TOP_LEVEL ON)
else()
  set(ANGIOMESH_TOP_LEVEL OFF)
endif()

option(ANGIOMESH_BUILD_TESTS "Build the GoogleTest suite" ${ANGIOMESH_TOP_LEVEL})
option(ANGIOMESH_BUILD_SERVER "Build the gRPC server, proto library and remote client commands" ON)
option(ANGIOMESH_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
option(ANGIOMESH_USE_CCACHE "Use ccache when it is installed" ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

if(ANGIOMESH_USE_CCACHE)
  find_program(ANGIOMESH_CCACHE ccache)
  if(ANGIOMESH_CCACHE)
    set(CMAKE_CXX_COMPILER_LAUNCHER ${ANGIOMESH_CCACHE})
    set(CMAKE_C_COMPILER_LAUNCHER ${ANGIOMESH_CCACHE})
  endif()
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(AngiomeshWarnings)
include(AngiomeshDependencies)

add_subdirectory(core)
if(ANGIOMESH_BUILD_SERVER AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/server/CMakeLists.txt)
  add_subdirectory(proto)
  add_subdirectory(server)
endif()
add_subdirectory(client)

if(ANGIOMESH_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
