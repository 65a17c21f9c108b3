add_executable(angiomesh
  main.cpp progress_display.cpp volume_commands.cpp phantom_command.cpp mesh_commands.cpp
  run_command.cpp)
target_link_libraries(angiomesh PRIVATE angiomesh::core angiomesh::allocator CLI11::CLI11)
angiomesh_target(angiomesh)
if(TARGET angiomesh_proto)
  target_sources(angiomesh PRIVATE remote_commands.cpp)
  target_link_libraries(angiomesh PRIVATE angiomesh::proto)
else()
  target_sources(angiomesh PRIVATE remote_commands_disabled.cpp)
endif()
