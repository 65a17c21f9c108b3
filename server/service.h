#pragma once
// The gRPC service angiomesh.v1.Meshing (callback API). Reactors only move messages: every disk
// or store access is handed to an Executor, and the pipeline runs on the JobQueue's workers.
#include "job_queue.h"

#include <grpcpp/impl/codegen/service_type.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>

namespace angiomesh::server {

struct ServiceOptions {
  int64_t max_upload_bytes = int64_t{2} << 30;  // bytes per SubmitJob upload
  int64_t max_voxels = int64_t{1} << 30;        // voxels per raw volume (files: checked on read)
  std::map<std::string, std::string> tokens;    // bearer token → tenant; empty = no auth
  int io_threads = 4;                           // executor threads for uploads/downloads
};

// Creates the service; `queue` must outlive it.
std::unique_ptr<grpc::Service> make_meshing_service(JobQueue& queue, ServiceOptions options);

// Reads a token file: one "<tenant> <token>" pair per line, '#' comments, blank lines ignored.
// Throws InvalidInput naming the line.
std::map<std::string, std::string> read_tokens(const std::filesystem::path& path);

}  // namespace angiomesh::server
