include(GoogleTest)

# Tests find ../shared/data through this path; tests that need it skip with a message when absent.
set(ANGIOMESH_SHARED_DATA "${PROJECT_SOURCE_DIR}/../shared/data" CACHE PATH "Real data folder")

add_library(angiomesh_test_support STATIC support/test_support.cpp)
target_include_directories(angiomesh_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(angiomesh_test_support PUBLIC angiomesh::core GTest::gtest)
target_compile_definitions(angiomesh_test_support PUBLIC
  ANGIOMESH_SHARED_DATA="${ANGIOMESH_SHARED_DATA}"
  ANGIOMESH_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}"
  ANGIOMESH_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
angiomesh_target(angiomesh_test_support)

# angiomesh_test(<name> [LABELS …] [LIBS …]): tests/<name>.cpp, discovered per TEST().
# Labels: unit (fast), data (../shared/data), slow (whole pipeline), e2e (server process).
function(angiomesh_test name)
  cmake_parse_arguments(ARG "" "" "LABELS;LIBS" ${ARGN})
  add_executable(${name} ${name}.cpp)
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/tests)
  target_link_libraries(${name} PRIVATE angiomesh_test_support GTest::gtest_main ${ARG_LIBS})
  angiomesh_target(${name})
  if(NOT ARG_LABELS)
    set(ARG_LABELS unit)
  endif()
  gtest_discover_tests(${name} PROPERTIES LABELS "${ARG_LABELS}" DISCOVERY_TIMEOUT 60)
endfunction()

angiomesh_test(util_test)
angiomesh_test(allocator_test LIBS angiomesh::allocator)
angiomesh_test(volume_test)
angiomesh_test(volume_data_test LABELS data)
angiomesh_test(mesh_test)
angiomesh_test(conform_test)
angiomesh_test(phantom_test)
angiomesh_test(levelset_test)
angiomesh_test(isosurface_test)
angiomesh_test(levelset_data_test LABELS data)
angiomesh_test(pipeline_data_test LABELS data)
angiomesh_test(conditioning_test)
angiomesh_test(skeleton_test)
angiomesh_test(segmentation_test)
angiomesh_test(junctions_test)
angiomesh_test(tubes_test)
angiomesh_test(assembly_test)
angiomesh_test(pipeline_test)
angiomesh_test(cli_test LABELS cli)
if(TARGET angiomesh-server)
  angiomesh_test(store_test LIBS angiomesh_server_lib)
  angiomesh_test(server_e2e_test LABELS e2e)
endif()

if(TARGET angiomesh-itk-baseline)
  # The baseline program itself: both stopping criteria on a phantom, and its input errors.
  set(baseline $<TARGET_FILE:angiomesh-itk-baseline> --case phantom:tree --repeat 1)
  add_test(NAME bench.ItkBaselineStopsAtTheGivenLevel COMMAND ${baseline} --seed 20,20,20 --level 2)
  set_tests_properties(bench.ItkBaselineStopsAtTheGivenLevel PROPERTIES LABELS cli
    PASS_REGULAR_EXPRESSION "\"alive_voxels\": [1-9][0-9]+,")
  add_test(NAME bench.ItkBaselineStopsAtTheGivenCount COMMAND ${baseline} --seed 20,20,20 --count 1000)
  # ITK's count criterion stops one voxel short of its target.
  set_tests_properties(bench.ItkBaselineStopsAtTheGivenCount PROPERTIES LABELS cli
    PASS_REGULAR_EXPRESSION "\"alive_voxels\": 999,")
  add_test(NAME bench.ItkBaselineRejectsASeedOutsideTheVolume COMMAND ${baseline} --seed 2000,20,20 --level 2)
  set_tests_properties(bench.ItkBaselineRejectsASeedOutsideTheVolume PROPERTIES LABELS cli
    PASS_REGULAR_EXPRESSION "a seed lies outside the volume")
  add_test(NAME bench.ItkBaselineAsksForAStoppingCriterion COMMAND ${baseline} --seed 20,20,20)
  set_tests_properties(bench.ItkBaselineAsksForAStoppingCriterion PROPERTIES LABELS cli
    PASS_REGULAR_EXPRESSION "give --level > 0, --count > 0 or --whole-volume")
endif()
