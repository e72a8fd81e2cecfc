"""Training in a child process for the UI: Blender never blocks, and Cancel kills it.

The child runs `dualpose.addon.cli.train_child` (torch only, no bpy) from this extension's
folder; a reader thread turns its JSON progress lines into a queue that a
modal operator drains on the main thread.
"""
import json
import queue
import subprocess
import sys
import threading

from . import paths

_BOOT = (
    "import importlib.util, sys\n"
    "root = sys.argv[1]\n"
    "spec = importlib.util.spec_from_file_location('dualpose', root + '/__init__.py', "
    "submodule_search_locations=[root])\n"
    "mod = importlib.util.module_from_spec(spec); sys.modules['dualpose'] = mod; spec.loader.exec_module(mod)\n"
    "from dualpose.addon.cli import train_child\n"
    "sys.exit(train_child.main(sys.argv[2:]))\n"
)


class TrainJob:
    def __init__(self, argv, extra_path=None):
        env_path = [p for p in sys.path if p]
        if extra_path:
            env_path.insert(0, extra_path)
        import os
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(env_path))
        self.proc = subprocess.Popen([sys.executable, "-c", _BOOT, str(paths.extension_root()), *argv],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.lines = queue.Queue()
        self.errors = []
        self.received = 0   # progress lines read so far
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.lines.put(json.loads(line))
                self.received += 1
            except ValueError:
                pass

    def _read_err(self):
        for line in self.proc.stderr:
            self.errors.append(line.strip())

    def poll(self):
        """(latest progress dict or None, finished?)"""
        last = None
        while True:
            try:
                last = self.lines.get_nowait()
            except queue.Empty:
                break
        return last, self.proc.poll() is not None

    def cancel(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def error(self):
        return next((e for e in reversed(self.errors) if e.startswith("error:")), self.errors[-1] if self.errors
                    else f"training exited with code {self.proc.returncode}")
