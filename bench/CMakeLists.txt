add_executable(angiomesh-bench bench.cpp itk_fast_marching.cpp)
target_link_libraries(angiomesh-bench PRIVATE angiomesh::core angiomesh::allocator CLI11::CLI11 ${ITK_LIBRARIES} ITKFastMarching)
target_include_directories(angiomesh-bench SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
angiomesh_target(angiomesh-bench)
