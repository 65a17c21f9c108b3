# angiomesh-server: the gRPC service over a durable SQLite job store (DESIGN §2).
# gRPC headers stay in service.cpp, status.cpp and main.cpp; the store and queue see only the
# generated protobuf messages.
find_package(OpenSSL REQUIRED COMPONENTS Crypto)

add_library(angiomesh_server_lib STATIC
  durable.cpp executor.cpp job_queue.cpp service.cpp sqlite_store.cpp status.cpp zip.cpp)
target_include_directories(angiomesh_server_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(angiomesh_server_lib
  PUBLIC angiomesh::core angiomesh::proto
  PRIVATE SQLite::SQLite3 ZLIB::ZLIB OpenSSL::Crypto spdlog::spdlog nlohmann_json::nlohmann_json)
angiomesh_target(angiomesh_server_lib)

add_executable(angiomesh-server main.cpp)
target_link_libraries(angiomesh-server PRIVATE angiomesh_server_lib angiomesh::allocator
  CLI11::CLI11 gRPC::grpc++_reflection)
angiomesh_target(angiomesh-server)
