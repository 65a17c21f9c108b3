#!/usr/bin/python3
"""Bounded load check of angiomesh-server on loopback.

Starts a server (--workers 1) on a temporary data dir, keeps one slow job running
(`angiomesh submit phantom:paper-scale`), queues 20 more jobs and opens 50 concurrent WatchJob
streams, then measures GetJob latency (p50/p99 over --calls calls) and the server's peak RSS
(VmHWM). Prints one JSON object. Run with /usr/bin/python3 (needs python3-grpcio):

    /usr/bin/python3 scripts/load_check.py --bin build/bin
    /usr/bin/python3 scripts/load_check.py --bin build/bin --slow-watchers 200 [--slow-input X]

The second form measures the memory bound of watchers that stop reading (see slow_watchers).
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


def status_bytes(pid, field):
    """A memory figure of /proc/PID/status in bytes: VmHWM (peak RSS) or VmRSS (current)."""
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return 0


def peak_rss_bytes(pid):
    return status_bytes(pid, "VmHWM")


def current_rss_bytes(pid):
    return status_bytes(pid, "VmRSS")


def slow_watchers(stub, args, address, pid):
    """--slow-watchers N: N WatchJob streams that read nothing while a job runs.

    Samples the server's RSS every 0.2 s from before the streams open to the job's end, then reads
    every stalled stream to its end and checks that it still got every stage's StageFinished and
    the terminal event (only intermediate progress may be coalesced away). Bounded buffers show as
    an RSS increase per stalled watcher that does not grow with the number of events the job sends
    (compare --slow-input phantom:tree with phantom:paper-scale).
    """
    job = subprocess.run([os.path.join(args.bin, "angiomesh"), "submit", args.slow_input,
                          "--json", "--server", address], capture_output=True, text=True,
                         check=True)
    job_id = json.loads(job.stdout.splitlines()[0])["job_id"]
    while stub.GetJob(pb.GetJobRequest(job_id=job_id)).state == pb.QUEUED:
        time.sleep(0.05)
    rss_before = current_rss_bytes(pid)
    stalled = [stub.WatchJob(pb.WatchJobRequest(job_id=job_id)) for _ in range(args.slow_watchers)]
    reader = {"events": 0, "finished": []}

    def read_all():
        for event in stub.WatchJob(pb.WatchJobRequest(job_id=job_id)):
            reader["events"] += 1
            if event.HasField("stage_finished"):
                reader["finished"].append(event.stage_finished.summary.name)

    fast = threading.Thread(target=read_all, daemon=True)
    fast.start()
    samples = []
    terminal = (pb.SUCCEEDED, pb.FAILED, pb.CANCELLED)
    while True:
        samples.append(current_rss_bytes(pid))
        if stub.GetJob(pb.GetJobRequest(job_id=job_id)).state in terminal:
            break
        time.sleep(0.2)
    samples.append(current_rss_bytes(pid))
    fast.join(timeout=30)
    counts, complete = [], 0
    for call in stalled:
        n, finished, ended = 0, [], False
        for event in call:
            n += 1
            if event.HasField("stage_finished"):
                finished.append(event.stage_finished.summary.name)
            ended |= event.HasField("finished")
        counts.append(n)
        complete += int(ended and finished == reader["finished"])
    mib = 2 ** 20
    return {
        "slow_input": args.slow_input,
        "job_state": pb.JobState.Name(stub.GetJob(pb.GetJobRequest(job_id=job_id)).state),
        "stalled_watchers": args.slow_watchers,
        "events_to_a_reading_watcher": reader["events"],
        "events_per_stalled_watcher_min": min(counts) if counts else 0,
        "events_per_stalled_watcher_max": max(counts) if counts else 0,
        "stalled_watchers_with_every_stage_and_the_end": complete,
        "server_rss_before_mib": round(rss_before / mib, 1),
        "server_rss_max_while_stalled_mib": round(max(samples) / mib, 1),
        "server_rss_at_end_mib": round(samples[-1] / mib, 1),
        "rss_samples": len(samples),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="build/bin", help="folder with angiomesh and angiomesh-server")
    ap.add_argument("--watchers", type=int, default=50)
    ap.add_argument("--queued", type=int, default=20)
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--slow-watchers", type=int, default=-1,
                    help="instead: N watchers that read nothing while one job runs (memory bound; "
                         "0 gives the baseline)")
    ap.add_argument("--slow-input", default="phantom:paper-scale",
                    help="the job for --slow-watchers")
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
        if args.slow_watchers >= 0:
            stub = rpc.MeshingStub(grpc.insecure_channel(address))
            print(json.dumps(slow_watchers(stub, args, address, server.pid)))
            return 0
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
