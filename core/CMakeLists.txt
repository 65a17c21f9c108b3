# The pipeline library. Headers live beside their sources (core/<stage>/x.h) and are included as
# "angiomesh/<stage>/x.h" through a link in the build tree, so no install step is needed.
set(ANGIOMESH_INCLUDE_ROOT ${PROJECT_BINARY_DIR}/include)
file(MAKE_DIRECTORY ${ANGIOMESH_INCLUDE_ROOT})
file(CREATE_LINK ${CMAKE_CURRENT_SOURCE_DIR} ${ANGIOMESH_INCLUDE_ROOT}/angiomesh SYMBOLIC)

# angiomesh_module(<name> SOURCES … [DEPS …]): one static library per stage, angiomesh::<name>.
function(angiomesh_module name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(angiomesh_${name} STATIC ${ARG_SOURCES})
  add_library(angiomesh::${name} ALIAS angiomesh_${name})
  target_include_directories(angiomesh_${name} PUBLIC ${ANGIOMESH_INCLUDE_ROOT})
  target_link_libraries(angiomesh_${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  angiomesh_target(angiomesh_${name})
endfunction()

foreach(stage util volume mesh phantom levelset isosurface conditioning skeleton segmentation junctions tubes assembly pipeline)
  add_subdirectory(${stage})
endforeach()

add_library(angiomesh_core INTERFACE)
add_library(angiomesh::core ALIAS angiomesh_core)
foreach(lib util volume mesh phantom levelset isosurface conditioning skeleton segmentation junctions tubes assembly pipeline)
  target_link_libraries(angiomesh_core INTERFACE angiomesh::${lib})
endforeach()
