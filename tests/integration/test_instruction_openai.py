"""The `openai` backend and the resilient wrapper: a scripted in-test HTTP server for retries,
timeouts and malformed replies, and a real llama.cpp OpenAI-compatible server on Gemma 3 270M."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest

from companion.errors import ModelUnavailable
from models.instruction import DEFAULT_ITEMS, OpenAiEncoderConfig, build_encoder
from models.instruction.embedding import EmbeddingEncoder
from models.instruction.openai_backend import LlmReplyError, OpenAiEncoder
from models.instruction.resilient import ResilientEncoder

pytestmark = pytest.mark.network


class ScriptedServer:
    """An OpenAI-shaped /v1/chat/completions that plays a script of responses, one per request:
    ("ok", text), ("status", code), ("raw", body), ("slow", seconds, text)."""

    def __init__(self) -> None:
        self.script: list[tuple] = []
        self.requests: list[dict] = []
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                owner.requests.append(
                    {"path": self.path, "body": body, "auth": self.headers.get("Authorization")}
                )
                step = owner.script.pop(0) if owner.script else ("status", 500)
                if step[0] == "slow":
                    time.sleep(step[1])
                    step = ("ok", step[2])
                if step[0] == "status":
                    self._send(step[1], b'{"error": "scripted"}')
                elif step[0] == "raw":
                    self._send(200, step[1])
                else:
                    reply = {"choices": [{"message": {"role": "assistant", "content": step[1]}}]}
                    self._send(200, json.dumps(reply).encode())

            def _send(self, code: int, payload: bytes) -> None:
                try:
                    self.send_response(code)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client timed out and left

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.base_url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    fake = ScriptedServer()
    yield fake
    fake.close()


@pytest.fixture(scope="module")
def embedding():
    return EmbeddingEncoder()


def resilient(server: ScriptedServer, embedding, **kwargs) -> ResilientEncoder:
    params = {"timeout_s": 5.0, "retries": 1} | kwargs
    return ResilientEncoder(OpenAiEncoder(server.base_url, "scripted", **params), embedding)


def test_a_good_reply_is_used_and_the_request_follows_the_paper(server, monkeypatch) -> None:
    monkeypatch.setenv("VLFLY_LLM_API_KEY", "secret-from-env")
    server.script = [("ok", "Goal Image: a photo of coffee cup")]
    encoder = build_encoder(OpenAiEncoderConfig(base_url=server.base_url, model="llama3"))
    result = encoder.encode("fly where I can get my morning caffeine", DEFAULT_ITEMS)
    assert (result.item, result.prompt, result.backend) == (
        "coffee cup",
        "a photo of coffee cup",
        "openai",
    )
    assert not result.fell_back and result.raw_reply == "Goal Image: a photo of coffee cup"
    (request,) = server.requests
    assert request["path"] == "/v1/chat/completions"
    assert request["auth"] == "Bearer secret-from-env"
    body = request["body"]
    assert body["model"] == "llama3" and body["temperature"] == 0
    assert "UAV navigation task" in body["messages"][0]["content"]
    assert "Instruction: fly where I can get my morning caffeine" in body["messages"][0]["content"]
    encoder.close()


def test_api_key_precedence(server, monkeypatch) -> None:
    monkeypatch.delenv("VLFLY_LLM_API_KEY", raising=False)
    monkeypatch.setenv("OPENAI_API_KEY", "openai-env")
    server.script = [("ok", "cat"), ("ok", "cat"), ("ok", "cat")]
    for key, expected in [("from-config", "Bearer from-config"), (None, "Bearer openai-env")]:
        with OpenAiEncoder(server.base_url, "m", api_key=key) as encoder:
            encoder.encode("fly to the cat", DEFAULT_ITEMS)
        assert server.requests[-1]["auth"] == expected
    monkeypatch.delenv("OPENAI_API_KEY")
    with OpenAiEncoder(server.base_url, "m") as encoder:
        encoder.encode("fly to the cat", DEFAULT_ITEMS)
    assert server.requests[-1]["auth"] is None


def test_a_500_is_retried(server, embedding) -> None:
    server.script = [("status", 500), ("ok", "Goal Image: a photo of rocket")]
    result = resilient(server, embedding).encode("find what launches satellites", DEFAULT_ITEMS)
    assert result.item == "rocket" and not result.fell_back
    assert len(server.requests) == 2


def test_persistent_500s_fall_back_to_embeddings(server, embedding) -> None:
    server.script = [("status", 500), ("status", 503)]
    bare = OpenAiEncoder(server.base_url, "m", retries=1)
    with pytest.raises(ModelUnavailable, match="HTTP 503"):
        bare.encode("go to the animal that purrs", DEFAULT_ITEMS)
    server.script = [("status", 500), ("status", 503)]
    result = resilient(server, embedding).encode("go to the animal that purrs", DEFAULT_ITEMS)
    assert result.fell_back and result.item == "cat" and result.backend == "embedding"
    assert "HTTP 503" in result.note and "fell back to embedding" in result.note


def test_a_4xx_is_not_retried(server, embedding) -> None:
    server.script = [("status", 401)]
    result = resilient(server, embedding).encode("fly to the moon", DEFAULT_ITEMS)
    assert result.fell_back and result.item == "moon" and "HTTP 401" in result.note
    assert len(server.requests) == 1


def test_a_slow_server_times_out_and_falls_back(server, embedding) -> None:
    server.script = [("slow", 3.0, "Goal Image: a photo of horse")] * 2
    start = time.perf_counter()
    result = resilient(server, embedding, timeout_s=0.4, retries=0).encode(
        "fly to what a jockey rides", DEFAULT_ITEMS
    )
    elapsed = time.perf_counter() - start
    assert result.fell_back and result.item == "horse"
    assert "Timeout" in result.note
    assert elapsed < 2.9  # did not wait for the slow reply


def test_a_slow_first_reply_is_retried_within_the_timeout(server, embedding) -> None:
    server.script = [
        ("slow", 3.0, "Goal Image: a photo of cat"),
        ("ok", "Goal Image: a photo of moon"),
    ]
    result = resilient(server, embedding, timeout_s=0.4, retries=1).encode(
        "fly to Earth's natural satellite", DEFAULT_ITEMS
    )
    assert result.item == "moon" and not result.fell_back


@pytest.mark.parametrize(
    "body",
    [
        b"not json at all",
        b'{"choices": []}',
        b'{"choices": [{"message": {"content": null}}]}',
        b'{"object": "error"}',
    ],
)
def test_malformed_bodies_raise_and_fall_back(server, embedding, body: bytes) -> None:
    server.script = [("raw", body)]
    with pytest.raises(LlmReplyError):
        OpenAiEncoder(server.base_url, "m").encode("fly to the cat", DEFAULT_ITEMS)
    server.script = [("raw", body)]
    result = resilient(server, embedding).encode("go to the tabby cat", DEFAULT_ITEMS)
    assert result.fell_back and result.item == "cat" and "malformed" in result.note


def test_an_off_list_reply_gets_one_corrective_retry(server, embedding) -> None:
    server.script = [("ok", "Goal Image: a photo of a dog"), ("ok", "Goal Image: a photo of cat")]
    result = resilient(server, embedding).encode("go to the animal that purrs", DEFAULT_ITEMS)
    assert result.item == "cat" and not result.fell_back and "retry succeeded" in result.note
    retry = server.requests[1]["body"]["messages"]
    assert [m["role"] for m in retry] == ["user", "assistant", "user"]
    assert retry[1]["content"] == "Goal Image: a photo of a dog"
    assert "exactly one of: cat, coffee cup" in retry[2]["content"]


@pytest.mark.parametrize(
    "replies",
    [
        ["Goal Image: a photo of a dog", "I would pick the dog."],
        ["Goal Image: a photo of cat or horse", "cat, horse"],
        ["", "   "],
    ],
)
def test_two_misses_fall_back_and_never_leave_the_list(server, embedding, replies) -> None:
    server.script = [("ok", reply) for reply in replies]
    result = resilient(server, embedding).encode("fly to the red motorbike", DEFAULT_ITEMS)
    assert result.fell_back and result.item == "motorcycle"
    assert result.note.count("attempt") == 2
    assert result.raw_reply == replies[1].strip()


def test_nothing_listening_falls_back(embedding) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    encoder = ResilientEncoder(
        OpenAiEncoder(f"http://127.0.0.1:{port}/v1", "m", timeout_s=1.0, retries=1), embedding
    )
    result = encoder.encode("fly to the astronaut", DEFAULT_ITEMS)
    assert result.fell_back and result.item == "astronaut" and "ConnectError" in result.note


# ---- a real OpenAI-compatible server: llama-cpp-python's, on the packaged Gemma 3 270M ----


@pytest.fixture(scope="module")
def llama_server(tmp_path_factory):
    pytest.importorskip("llama_cpp.server", reason="llama-cpp-python[server] is not installed")
    from models.instruction.llama_cpp_backend import packaged_gemma_path

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    command = [sys.executable, "-m", "llama_cpp.server", "--model", str(packaged_gemma_path()),
               "--host", "127.0.0.1", "--port", str(port), "--n_ctx", "2048",
               "--n_threads", "2", "--n_threads_batch", "2"]  # fmt: skip
    # The base Gemma GGUF carries no chat template; llama-cpp-python's "gemma" format supplies
    # one. The log goes to a file: a full stderr pipe would block the server.
    command += ["--chat_format", "gemma"]
    log_path = tmp_path_factory.mktemp("llama_server") / "server.log"
    log = log_path.open("wb")
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    base_url = f"http://127.0.0.1:{port}/v1"
    try:
        deadline = time.monotonic() + 120
        model_id = None
        while time.monotonic() < deadline and process.poll() is None:
            try:
                models = httpx.get(f"{base_url}/models", timeout=2.0).json()
                model_id = models["data"][0]["id"]
                break
            except (httpx.HTTPError, KeyError, IndexError, ValueError):
                time.sleep(0.5)
        if model_id is None:
            pytest.fail(f"llama_cpp.server did not come up: {log_path.read_text()[-2000:]}")
        yield base_url, model_id
    finally:
        process.kill()
        process.wait(timeout=10)
        log.close()


@pytest.mark.loose_timing  # an LLM's reply within 120 s: no deadline a busy core breaks
def test_real_llama_cpp_server_end_to_end(llama_server, embedding) -> None:
    base_url, model_id = llama_server
    bare = OpenAiEncoder(base_url, model_id, timeout_s=120.0, retries=0)
    reply = bare.encode("fly to the coffee cup", DEFAULT_ITEMS)  # the server really answers
    assert reply.raw_reply.strip(), "the server answered with an empty reply"
    assert reply.backend == "openai"
    assert reply.item is None or reply.item in {i.name for i in DEFAULT_ITEMS}
    encoder = ResilientEncoder(bare, embedding)
    names = {item.name for item in DEFAULT_ITEMS}
    for instruction in ["go to the animal that purrs"]:
        result = encoder.encode(instruction, DEFAULT_ITEMS)
        assert result.item in names
        assert "Error" not in result.note and "HTTP" not in result.note  # no transport failure
        if result.fell_back:
            assert "attempt 2" in result.note and result.backend == "embedding"
        else:
            assert result.backend == "openai" and result.prompt == f"a photo of {result.item}"
    bare.close()
