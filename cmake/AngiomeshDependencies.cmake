# Every dependency comes from Debian 12 packages (scripts/install-deps).
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(Threads REQUIRED)
# Ask for config packages explicitly: CGAL's own FindOpenMesh/FindEigen3 modules shadow them and fail.
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenMesh CONFIG REQUIRED)
find_package(CGAL CONFIG REQUIRED)
find_package(spdlog CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(TBB CONFIG REQUIRED)
find_package(ZLIB REQUIRED)
find_package(ITK 5.2 REQUIRED COMPONENTS
  ITKCommon ITKIOImageBase ITKIONIFTI ITKIONRRD ITKIOMeta ITKIOVTK ITKIOGDCM ITKGDCM ITKFastMarching)
find_package(SQLite3 REQUIRED)
# gperftools' tcmalloc (libgoogle-perftools-dev), the entry points' allocator (core/util/allocator.h).
find_library(TCMALLOC_MINIMAL_LIBRARY NAMES tcmalloc_minimal REQUIRED)
find_path(GPERFTOOLS_INCLUDE_DIR gperftools/malloc_extension.h REQUIRED)
add_library(gperftools::tcmalloc_minimal UNKNOWN IMPORTED)
set_target_properties(gperftools::tcmalloc_minimal PROPERTIES
  IMPORTED_LOCATION ${TCMALLOC_MINIMAL_LIBRARY}
  INTERFACE_INCLUDE_DIRECTORIES ${GPERFTOOLS_INCLUDE_DIR})
if(ANGIOMESH_BUILD_SERVER)
  find_package(Protobuf CONFIG QUIET)
  if(NOT Protobuf_FOUND)
    find_package(Protobuf REQUIRED)
  endif()
  find_package(gRPC CONFIG REQUIRED)
endif()
if(ANGIOMESH_BUILD_TESTS)
  find_package(GTest CONFIG REQUIRED)
endif()
