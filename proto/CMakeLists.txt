# The API library: generated protobuf + gRPC code for proto/angiomesh/v1/*.proto.
# Generated headers are included as "angiomesh/v1/meshing.pb.h" / "angiomesh/v1/meshing.grpc.pb.h".
file(GLOB ANGIOMESH_PROTO_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/angiomesh/v1/*.proto)
set(ANGIOMESH_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${ANGIOMESH_PROTO_OUT})

add_library(angiomesh_proto STATIC ${ANGIOMESH_PROTO_FILES})
add_library(angiomesh::proto ALIAS angiomesh_proto)
target_link_libraries(angiomesh_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_include_directories(angiomesh_proto SYSTEM PUBLIC ${ANGIOMESH_PROTO_OUT})
target_compile_features(angiomesh_proto PUBLIC cxx_std_20)

protobuf_generate(TARGET angiomesh_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${ANGIOMESH_PROTO_OUT})
protobuf_generate(TARGET angiomesh_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=\$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${ANGIOMESH_PROTO_OUT})
