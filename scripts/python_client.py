#!/usr/bin/python3
"""A second angiomesh client, in Python, built from proto/angiomesh/v1/meshing.proto alone.

Proof that other services can integrate from the proto: it compiles the proto with grpc_tools at
start (Debian: python3-grpcio, python3-grpc-tools; run with /usr/bin/python3), submits a raw-voxel
volume (a synthetic Y-shaped vessel made with the standard library only), watches the job to its
end and downloads the mesh.

    /usr/bin/python3 scripts/python_client.py --server 127.0.0.1:50051 demo -o mesh.obj
    /usr/bin/python3 scripts/python_client.py --server … bad-upload truncated|checksum|…

`bad-upload KIND` sends one malformed SubmitJob stream and prints the status code the server
answered (exit 0 when the server refused it, 1 when it accepted it).
"""
import argparse
import atexit
import hashlib
import math
import os
import shutil
import struct
import sys
import tempfile

import grpc
from grpc_tools import protoc

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_ROOT = os.path.join(HERE, "..", "proto")


def load_api():
    out = tempfile.mkdtemp(prefix="angiomesh-py-")
    atexit.register(shutil.rmtree, out, ignore_errors=True)
    args = ["protoc", "-I" + PROTO_ROOT, "--python_out=" + out, "--grpc_python_out=" + out,
            os.path.join(PROTO_ROOT, "angiomesh", "v1", "meshing.proto")]
    if protoc.main(args) != 0:
        sys.exit("cannot compile meshing.proto")
    for folder in ("angiomesh", os.path.join("angiomesh", "v1")):
        open(os.path.join(out, folder, "__init__.py"), "a").close()
    sys.path.insert(0, out)
    from angiomesh.v1 import meshing_pb2, meshing_pb2_grpc  # noqa: E402
    return meshing_pb2, meshing_pb2_grpc


pb, rpc = load_api()
CHUNK = 1 << 20


def vessel_volume(n=40):
    """A Y-shaped bright tube in a dark box, uint8 voxels, i fastest."""
    def seg_dist(p, a, b):
        ab = [b[i] - a[i] for i in range(3)]
        ap = [p[i] - a[i] for i in range(3)]
        t = max(0.0, min(1.0, sum(ab[i] * ap[i] for i in range(3)) / sum(x * x for x in ab)))
        return math.dist(p, [a[i] + t * ab[i] for i in range(3)])
    c = n / 2
    segments = [((c, c, 4), (c, c, c)), ((c, c, c), (c - 10, c, n - 5)),
                ((c, c, c), (c + 10, c, n - 5))]
    data = bytearray(n * n * n)
    for k in range(n):
        for j in range(n):
            for i in range(n):
                d = min(seg_dist((i, j, k), a, b) for a, b in segments)
                data[i + n * (j + n * k)] = 220 if d < 3.5 else 20
    return n, bytes(data)


def spec_for(dims, scalar, **kw):
    raw = pb.RawVolumeHeader(dims=list(dims), spacing=[0.5, 0.5, 0.5], type=scalar)
    return pb.JobSpec(raw=raw, **kw)


def stream(spec, data, sha=None, end=True, chunk=CHUNK):
    yield pb.SubmitJobRequest(spec=spec)
    for off in range(0, len(data), chunk):
        yield pb.SubmitJobRequest(chunk=data[off:off + chunk])
    if end:
        digest = sha if sha is not None else hashlib.sha256(data).hexdigest()
        yield pb.SubmitJobRequest(end=pb.UploadEnd(sha256=digest))


def metadata(token):
    return [("authorization", "Bearer " + token)] if token else []


def demo(stub, args):
    n, data = vessel_volume()
    spec = spec_for((n, n, n), pb.UINT8, labels={"client": "python"})
    job = stub.SubmitJob(stream(spec, data), metadata=metadata(args.token))
    print("submitted", job.job_id, pb.JobState.Name(job.state))
    final = None
    for event in stub.WatchJob(pb.WatchJobRequest(job_id=job.job_id), metadata=metadata(args.token)):
        kind = event.WhichOneof("event")
        if kind == "stage_started":
            print("stage", event.stage_started.stage, "started")
        elif kind == "stage_finished":
            s = event.stage_finished.summary
            print("stage", s.name, "finished in %.3f s" % s.seconds)
        elif kind == "finished":
            final = event.finished
            print("job", pb.JobState.Name(final.state), final.error_message)
    if final is None or final.state != pb.SUCCEEDED:
        return 4
    ext = os.path.splitext(args.output)[1].lower().lstrip(".") or "ply"
    fmt = {"obj": pb.FORMAT_OBJ, "ply": pb.FORMAT_PLY, "off": pb.FORMAT_OFF, "vtk": pb.FORMAT_VTK,
           "stl": pb.FORMAT_STL, "pb": pb.FORMAT_PROTO_MESH}.get(ext, pb.FORMAT_PLY)
    sha, size = hashlib.sha256(), 0
    with open(args.output + ".partial", "wb") as out:
        trailer = None
        for chunk in stub.GetArtifact(pb.GetArtifactRequest(job_id=job.job_id, format=fmt),
                                      metadata=metadata(args.token)):
            which = chunk.WhichOneof("chunk")
            if which == "data":
                out.write(chunk.data)
                sha.update(chunk.data)
                size += len(chunk.data)
            elif which == "trailer":
                trailer = chunk.trailer
    if trailer is None or trailer.sha256 != sha.hexdigest() or trailer.bytes != size:
        sys.exit("download corrupt")
    os.replace(args.output + ".partial", args.output)
    print("wrote", args.output, size, "bytes")
    return 0


def bad_upload(stub, args):
    n = 8
    good = bytes(n * n * n)
    kind = args.kind
    if kind == "truncated":
        requests = stream(spec_for((n, n, n), pb.UINT8), good, end=False)
    elif kind == "checksum":
        requests = stream(spec_for((n, n, n), pb.UINT8), good, sha="0" * 64)
    elif kind == "header-mismatch":
        requests = stream(spec_for((n, n, n), pb.UINT16), good)
    elif kind == "unknown-encoding":
        requests = stream(pb.JobSpec(file_encoding=99), good)
    elif kind == "too-many-voxels":
        requests = stream(spec_for((4000, 4000, 4000), pb.UINT8), good)
    elif kind == "oversized-chunk":
        big = bytes(CHUNK + 1)
        requests = stream(spec_for((len(big), 1, 1), pb.UINT8), big, chunk=len(big))
    else:
        sys.exit("unknown kind " + kind)
    try:
        job = stub.SubmitJob(requests, metadata=metadata(args.token))
    except grpc.RpcError as e:
        print(kind, e.code().name, e.details())
        return 0
    print(kind, "ACCEPTED", job.job_id)
    return 1


def slow_watch(stub, args):
    """Opens WatchJob, reads nothing for --delay seconds, then reads the stream to its end."""
    import json
    import time
    call = stub.WatchJob(pb.WatchJobRequest(job_id=args.job), metadata=metadata(args.token))
    time.sleep(args.delay)
    sequences, finished, terminal = [], [], ""
    for event in call:
        sequences.append(event.sequence)
        if event.HasField("stage_finished"):
            finished.append(event.stage_finished.summary.name)
        if event.HasField("finished"):
            terminal = pb.JobState.Name(event.finished.state)
    print(json.dumps({"events": len(sequences),
                      "increasing": all(a < b for a, b in zip(sequences, sequences[1:])),
                      "stages_finished": finished, "terminal": terminal}))
    return 0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", default=os.environ.get("ANGIOMESH_SERVER", "127.0.0.1:50051"))
    parser.add_argument("--token", default=os.environ.get("ANGIOMESH_TOKEN", ""))
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="submit a raw-voxel phantom, watch it, fetch the mesh")
    d.add_argument("-o", "--output", default="python-mesh.obj")
    b = sub.add_parser("bad-upload", help="send one malformed upload")
    b.add_argument("kind", choices=["truncated", "checksum", "header-mismatch", "unknown-encoding",
                                    "too-many-voxels", "oversized-chunk"])
    w = sub.add_parser("slow-watch", help="watch a job but start reading only after a delay")
    w.add_argument("job")
    w.add_argument("--delay", type=float, default=3.0)
    args = parser.parse_args()
    options = [("grpc.max_send_message_length", 8 << 20)]
    with grpc.insecure_channel(args.server, options=options) as channel:
        stub = rpc.MeshingStub(channel)
        commands = {"demo": demo, "bad-upload": bad_upload, "slow-watch": slow_watch}
        return commands[args.command](stub, args)


if __name__ == "__main__":
    sys.exit(main())
