#!/usr/bin/python3
"""Bounded load check of angiomesh-server on loopback.

Starts a server (--workers 1) on a temporary data dir, keeps one slow job running
(`angiomesh submit phantom:paper-scale`), queues 20 more jobs and opens 50 concurrent WatchJob
streams, then measures GetJob latency (p50/p99 over --calls calls) and the server's peak RSS
(VmHWM). Prints one JSON object. Run with /usr/bin/python3 (needs python3-grpcio):

    /usr/bin/python3 scripts/load_check.py --bin build/bin
"""
import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import python_client as pc  # noqa: E402  (compiles the proto)
import grpc  # noqa: E402

pb, rpc = pc.pb, pc.rpc


def peak_rss_bytes(pid):
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="build/bin", help="folder with angiomesh and angiomesh-server")
    ap.add_argument("--watchers", type=int, default=50)
    ap.add_argument("--queued", type=int, default=20)
    ap.add_argument("--calls", type=int, default=1000)
    args = ap.parse_args()

    tmp = tempfile.mkdtemp(prefix="angiomesh-load-")
    port_file = os.path.join(tmp, "port")
    server = subprocess.Popen([os.path.join(args.bin, "angiomesh-server"), "--listen",
                               "127.0.0.1:0", "--data-dir", os.path.join(tmp, "data"),
                               "--port-file", port_file, "--workers", "1", "--log-level", "warn"])
    try:
        for _ in range(300):
            if os.path.exists(port_file):
                break
            time.sleep(0.05)
        address = "127.0.0.1:" + open(port_file).read().strip()
        slow = subprocess.run([os.path.join(args.bin, "angiomesh"), "submit", "phantom:paper-scale",
                               "--json", "--server", address], capture_output=True, text=True,
                              check=True)
        slow_id = json.loads(slow.stdout.splitlines()[0])["job_id"]
        channel = grpc.insecure_channel(address)
        stub = rpc.MeshingStub(channel)
        n, data = pc.vessel_volume(24)
        queued = []
        for i in range(args.queued):
            spec = pc.spec_for((n, n, n), pb.UINT8, labels={"load": str(i)})
            queued.append(stub.SubmitJob(pc.stream(spec, data)).job_id)
        while stub.GetJob(pb.GetJobRequest(job_id=slow_id)).state == pb.QUEUED:
            time.sleep(0.05)

        events = [0] * args.watchers
        streams = []

        def watch(k, job_id):
            call = stub.WatchJob(pb.WatchJobRequest(job_id=job_id))
            streams.append(call)
            try:
                for _ in call:
                    events[k] += 1
            except grpc.RpcError:
                pass

        threads = []
        for k in range(args.watchers):
            job_id = slow_id if k % 2 == 0 else queued[k % len(queued)]
            t = threading.Thread(target=watch, args=(k, job_id), daemon=True)
            t.start()
            threads.append(t)
        time.sleep(1.0)

        latencies = []
        ids = [slow_id] + queued
        for i in range(args.calls):
            t0 = time.perf_counter()
            stub.GetJob(pb.GetJobRequest(job_id=ids[i % len(ids)]))
            latencies.append((time.perf_counter() - t0) * 1000)
        latencies.sort()
        running = stub.GetJob(pb.GetJobRequest(job_id=slow_id))
        result = {
            "watchers": args.watchers,
            "queued_jobs": sum(1 for j in queued
                               if stub.GetJob(pb.GetJobRequest(job_id=j)).state == pb.QUEUED),
            "running_job_state": pb.JobState.Name(running.state),
            "getjob_calls": args.calls,
            "getjob_p50_ms": round(latencies[len(latencies) // 2], 3),
            "getjob_p99_ms": round(latencies[int(len(latencies) * 0.99) - 1], 3),
            "watcher_events_received": sum(events),
            "server_peak_rss_mib": round(peak_rss_bytes(server.pid) / 2**20, 1),
        }
        for call in streams:
            call.cancel()
        print(json.dumps(result))
        return 0
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
