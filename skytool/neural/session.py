"""An onnxruntime session over an exported neural sky model, run in CPU-sized blocks on a thread pool."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from skytool.errors import ArtefactError

#: Rows per onnxruntime call: about twice as fast on 2 cores as one call over a whole envmap.
BATCH_ROWS = 65536


class OnnxEvaluator:
    """An onnxruntime session over an exported model: inputs ``view`` (N, 3) and ``sky`` (1, 5), output
    ``radiance`` (N, 3).

    Large inputs run as blocks of :data:`BATCH_ROWS` rows, one single-threaded ``run`` per block on a
    pool of ``threads`` (onnxruntime releases the GIL and a session may run concurrently). On 2 cores
    this took 0.75 of the time of onnxruntime's own intra-op threads over the same blocks: the graph is
    a chain of light element-wise kernels, and splitting each of them over threads costs more than it
    gains. Each block writes its own rows, so the result does not depend on the thread count.
    """

    def __init__(self, model_bytes_or_path: bytes | str, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.threads = max(1, threads or os.cpu_count() or 1)
        self._pool: ThreadPoolExecutor | None = None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        opts.add_session_config_entry("session.set_denormal_as_zero", "1")  # denormals stall x86 cores
        try:
            self.session = ort.InferenceSession(model_bytes_or_path, opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            where = model_bytes_or_path if isinstance(model_bytes_or_path, str) else "model"
            raise ArtefactError(f"{where}: not a loadable ONNX model ({' '.join(str(exc).split())[:200]})") from None
        self.where = model_bytes_or_path if isinstance(model_bytes_or_path, str) else "model"
        names = [i.name for i in self.session.get_inputs()]
        if names != ["view", "sky"]:
            raise ArtefactError(f"{self.where}: expected inputs view and sky, found {', '.join(names)}")
        outputs = self.session.get_outputs()
        shape = list(outputs[0].shape) if outputs else []
        if len(outputs) != 1 or len(shape) != 2 or shape[1] != 3:
            found = ", ".join(f"{o.name} {list(o.shape)}" for o in outputs) or "none"
            raise ArtefactError(f"{self.where}: expected one output radiance of shape (N, 3), found {found}")

    def metadata(self) -> dict[str, str]:
        """The model's metadata_props, as onnxruntime reads them (no onnx package needed)."""
        return dict(self.session.get_modelmeta().custom_metadata_map)

    def __call__(self, view: np.ndarray, sky: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Radiance (N, 3) float32; ``out``, a float32 (N, 3) array, receives it without a copy."""
        view = np.ascontiguousarray(view, dtype=np.float32)
        sky = np.ascontiguousarray(sky, dtype=np.float32)
        if out is None:
            out = np.empty((view.shape[0], 3), dtype=np.float32)
        elif out.shape != (view.shape[0], 3) or out.dtype != np.float32:
            raise ValueError(f"out must be float32 ({view.shape[0]}, 3), got {out.dtype} {out.shape}")
        if sky.shape[0] == 1:
            n = view.shape[0]
            rows = max(1024, min(BATCH_ROWS, -(-n // self.threads)))
            blocks = [slice(a, min(a + rows, n)) for a in range(0, n, rows)]

            def run(block: slice) -> None:
                got = self.session.run(None, {"view": view[block], "sky": sky})[0]
                if got.shape != (block.stop - block.start, 3):  # a (N, 1) output would broadcast into grey
                    raise ArtefactError(f"{self.where}: the model returned radiance of shape {got.shape}")
                out[block] = got

            if len(blocks) <= 1 or self.threads == 1:
                for block in blocks:
                    run(block)
            else:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="skytool-onnx")
                for future in [self._pool.submit(run, b) for b in blocks]:
                    future.result()
        else:  # one sky state per row: evaluate each state's rows together
            states, inverse = np.unique(sky, axis=0, return_inverse=True)
            for k, state in enumerate(states):
                rows = np.nonzero(inverse.reshape(-1) == k)[0]
                out[rows] = self(view[rows], state[None, :])
        return out
