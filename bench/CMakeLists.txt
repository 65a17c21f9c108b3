# ITK's fast marching, the level set's baseline, compiled once for both programs below.
add_library(angiomesh_itk_fast_marching STATIC itk_fast_marching.cpp)
target_link_libraries(angiomesh_itk_fast_marching PUBLIC ${ITK_LIBRARIES} ITKFastMarching)
target_include_directories(angiomesh_itk_fast_marching SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
angiomesh_target(angiomesh_itk_fast_marching)

# Cases and their normalised volumes, for both programs.
add_library(angiomesh_bench_cases STATIC cases.cpp)
target_link_libraries(angiomesh_bench_cases PUBLIC angiomesh::core)
angiomesh_target(angiomesh_bench_cases)

add_executable(angiomesh-bench bench.cpp)
target_link_libraries(angiomesh-bench PRIVATE angiomesh_bench_cases angiomesh::allocator CLI11::CLI11 angiomesh_itk_fast_marching)
angiomesh_target(angiomesh-bench)

# ITK's fast marching alone on glibc's allocator: no angiomesh::allocator here (see the file).
add_executable(angiomesh-itk-baseline itk_baseline.cpp)
target_link_libraries(angiomesh-itk-baseline PRIVATE angiomesh_bench_cases CLI11::CLI11 angiomesh_itk_fast_marching)
angiomesh_target(angiomesh-itk-baseline)
