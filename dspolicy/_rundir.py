"""Run directories: one writer at a time, and files owned by the run that wrote them.

Every command that writes into a folder (``fit``, ``improve``, ``compare``,
``simulate``, ``demo``) opens it as a :class:`RunDir`:

- **One writer.**  The run holds an exclusive ``fcntl.flock`` on
  ``.dspolicy-lock`` in the folder for its whole lifetime.  The kernel
  releases it when the process ends, however it ends (``kill -9`` too), so
  a lock is never stale.  A second process is refused at once.
- **Owned files.**  ``.dspolicy-run.json`` (the manifest) records the kind of
  run (``"improve"``, ``"fit"``, ...), who started it (``owner``: the command,
  or ``"demo"`` for the demo's parts), the files it writes, and the run's
  identity (the hash of its resolved config, for a resume).  A run writes
  only its declared file names.  It refuses a folder where one of them
  exists and the manifest does not say that a run of the same kind wrote
  it, a folder that holds another kind of run, and an output that is one of
  its inputs.  Files it did not write are never deleted or overwritten.
- **Starting afresh.**  :meth:`RunDir.open` with ``fresh=True`` (the demo)
  deletes the files that the manifest says an earlier run of the same owner
  wrote, and nothing else.

The checks run before anything is written; a refusal leaves the folder as
it was (docs/reliability.md).
"""

from __future__ import annotations

import errno
import fcntl
import os

from ._io import read_json, write_json
from .exceptions import DSPolicyError

__all__ = ["RunDir", "RunDirError", "MANIFEST", "LOCK", "MANIFEST_VERSION", "read_job"]

MANIFEST = ".dspolicy-run.json"
LOCK = ".dspolicy-lock"
MANIFEST_VERSION = 1


class RunDirError(DSPolicyError):
    """A run directory that this run may not write: locked, another run's, or a user's files."""


class IdentityError(RunDirError):
    """A resume whose run identity (its config hash) is not the folder's run's."""


def read_job(path, version, identity, fields=(), what="a finished job of this sweep", error=RunDirError):
    """The ``job.json`` document of a sweep's job folder, checked: its version, its identity and its fields.

    Parameters
    ----------
    path : str
        The job's ``job.json``.
    version : int
        The format the caller writes.
    identity : str
        The job's identity (a config or settings hash) the document must hold.
    fields : sequence of str
        Keys the document must have.
    what : str
        What it should be, for the message (``"a finished job of this compare"``).
    error : type
        The exception raised (a :class:`~dspolicy.exceptions.DSPolicyError`).

    Raises
    ------
    error
        Naming the file, what is wrong with it (not an object, its version, its identity, a missing field),
        and ``use another --out``.
    """
    doc = read_json(path)
    if not isinstance(doc, dict):
        why = "not a JSON object"
    elif doc.get("version") != version:
        why = f"version {str(doc.get('version'))[:12]}, this dspolicy writes {version}"
    elif doc.get("identity") != identity:
        why = f"made with another config (identity {str(doc.get('identity'))[:12]}, this one {identity[:12]})"
    else:
        missing = [k for k in fields if k not in doc]
        if not missing:
            return doc
        why = f"no field {missing[0]!r}"
    raise error(f"{path}: not {what} ({why}); use another --out")


def _same_file(a, b):
    return os.path.realpath(a) == os.path.realpath(b)


class RunDir:
    """A folder that one run writes.

    Parameters
    ----------
    path : str
        The folder (created by :meth:`open` if missing).
    kind : str
        The kind of run: ``"fit"``, ``"improve"``, ``"compare"``,
        ``"simulate"``.
    files : sequence of str
        The names the run may write in ``path``.
    owner : str, optional
        Who starts the run (default: ``kind``); ``"demo"`` for the demo's
        parts, which it may restart.
    inputs : sequence of str, optional
        Files the run reads; none of them may be an output.

    Examples
    --------
    >>> import tempfile, os
    >>> folder = os.path.join(tempfile.mkdtemp(), "run")
    >>> with RunDir(folder, "fit", ["model.json"]).open() as rd:
    ...     _ = rd.path("model.json")
    >>> sorted(os.listdir(folder))
    ['.dspolicy-lock', '.dspolicy-run.json']
    """

    def __init__(self, path, kind, files, *, owner=None, inputs=()):
        self.root = os.fspath(path)
        self.kind = kind
        self.files = tuple(files)
        self.owner = owner or kind
        self.inputs = tuple(os.fspath(p) for p in inputs if p is not None)
        self._fd = None
        self._created = False
        self.manifest = None

    # -- reading ----------------------------------------------------------------
    def path(self, name):
        """The path of the output ``name`` (one of :attr:`files`)."""
        if name not in self.files:
            raise ValueError(f"{name!r} is not a declared output of this {self.kind} run")
        return os.path.join(self.root, name)

    def read_manifest(self):
        """The manifest of the folder, or None if it has none."""
        p = os.path.join(self.root, MANIFEST)
        if not os.path.exists(p):
            return None
        doc = read_json(p)
        if not isinstance(doc, dict) or not isinstance(doc.get("files"), list) or "kind" not in doc:
            raise RunDirError(f"{p}: not a dspolicy run manifest; choose another output folder")
        if doc.get("version") != MANIFEST_VERSION:
            raise RunDirError(f"{p}: manifest version {doc.get('version')!r}, this dspolicy reads version "
                              f"{MANIFEST_VERSION}; choose another output folder")
        return doc

    def check(self, *, resume=False, fresh=False, identity=None, has_run=None):
        """Refuse a folder this run may not write; writes nothing.

        Parameters
        ----------
        resume : bool
            The run continues the one in the folder: its identity must match.
        fresh : bool
            The run replaces an earlier run of the same owner (the demo).
        identity : str, optional
            The run's identity (a config hash).
        has_run : str, optional
            The name of the file whose presence means "a run is here" (the
            checkpoint); without ``resume`` or ``fresh`` such a folder is refused.

        Returns
        -------
        dict or None
            The folder's manifest.

        Raises
        ------
        RunDirError
        """
        root = self.root
        if os.path.exists(root) and not os.path.isdir(root):
            raise RunDirError(f"{root}: exists and is not a folder; choose another output folder")
        for name in self.files:
            for inp in self.inputs:
                if os.path.exists(inp) and os.path.exists(os.path.join(root, name)) and \
                        _same_file(inp, os.path.join(root, name)):
                    raise RunDirError(f"{inp} is an input of this run and would be overwritten as {name}; "
                                      f"choose another output folder")
        man = self.read_manifest() if os.path.isdir(root) else None
        present = [n for n in self.files if os.path.lexists(os.path.join(root, n))]
        links = [n for n in present if os.path.islink(os.path.join(root, n))]
        if links:  # a write would go through the link, to a file outside the folder
            raise RunDirError(f"{os.path.join(root, links[0])} is a symbolic link; dspolicy does not write through "
                              f"links in a run folder (choose another output folder)")
        if man is None:
            if present:
                raise RunDirError(f"{root} holds {', '.join(present)}, which no dspolicy run claims (no {MANIFEST}: "
                                  f"yours, or an older dspolicy's); choose another output folder (nothing was "
                                  f"changed)")
            return None
        if man["kind"] != self.kind:
            raise RunDirError(f"{root} holds a '{man['kind']}' run, and this '{self.kind}' run needs a folder of its "
                              f"own (choose another output folder)")
        foreign = [n for n in present if n not in man["files"]]
        if foreign:
            raise RunDirError(f"{root} holds {', '.join(foreign)}, which the dspolicy run there did not write; "
                              f"choose another output folder (nothing was changed)")
        running = has_run is not None and os.path.exists(os.path.join(root, has_run))
        if fresh and man.get("owner") != self.owner:
            raise RunDirError(f"{root} holds a run started by '{man.get('owner')}', which the {self.owner} "
                              f"does not replace; choose another output folder")
        if resume and running and identity is not None and man.get("identity") != identity:
            raise IdentityError(f"{root}: the run there was made with another task or model (config hash "
                                f"{str(man.get('identity'))[:12]}, this one {identity[:12]}); --resume needs the "
                                f"same config, or use another --out")
        if running and not (resume or fresh):
            raise RunDirError(f"{root} already holds a run; use --resume to continue it or --out for a new one")
        return man

    # -- writing ----------------------------------------------------------------
    def open(self, *, resume=False, fresh=False, identity=None, has_run=None):
        """Lock the folder, check it (:meth:`check`), clear it if ``fresh``, and write the manifest.

        Returns ``self``, a context manager that releases the lock.
        """
        self.check(resume=resume, fresh=fresh, identity=identity, has_run=has_run)  # before creating anything
        created = not os.path.isdir(self.root)
        try:
            os.makedirs(self.root, exist_ok=True)
            fd = os.open(os.path.join(self.root, LOCK), os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot write to {self.root}: {exc.strerror}", self.root) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            # the lock file may have been removed (by a run that created the folder and failed) between our
            # open and our flock: then we hold a lock nobody else sees, so refuse as if it were taken
            stale = os.fstat(fd).st_ino != os.stat(os.path.join(self.root, LOCK)).st_ino
        except FileNotFoundError:
            stale = True
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunDirError(f"{self.root}: another dspolicy process is writing this folder; wait for it "
                                  f"or choose another output folder") from None
            raise
        if stale:
            os.close(fd)
            raise RunDirError(f"{self.root}: another dspolicy process was writing this folder; try again")
        self._fd = fd
        self._created = created
        try:
            # checked again under the lock: another process may have written the folder meanwhile
            man = self.check(resume=resume, fresh=fresh, identity=identity, has_run=has_run)
            if fresh and man is not None:
                for name in man["files"]:
                    p = os.path.join(self.root, name)
                    if name in self.files and os.path.isfile(p) and not os.path.islink(p):
                        os.remove(p)
            # the files of earlier runs that are still here stay claimed; a continued run keeps its owner
            kept = [] if man is None else [n for n in man["files"] if n not in self.files
                                           and os.path.lexists(os.path.join(self.root, n))]
            owner = man.get("owner", self.owner) if (man is not None and not fresh) else self.owner
            self.manifest = {"format": "dspolicy-run", "version": MANIFEST_VERSION, "kind": self.kind,
                             "owner": owner, "files": list(self.files) + kept,
                             "identity": identity if identity is not None else (man or {}).get("identity")}
            write_json(os.path.join(self.root, MANIFEST), self.manifest)
        except BaseException:
            self.close(remove=created)
            raise
        return self

    def close(self, remove=False):
        """Release the lock (``remove``: and delete the folder this run created, if nothing else is in it).

        The manifest then claims only the files that exist: a name the run
        declared but did not write stays free for the user.
        """
        if self._fd is None:
            return
        if not remove and self.manifest is not None:
            written = [n for n in self.manifest["files"] if os.path.lexists(os.path.join(self.root, n))]
            if written != self.manifest["files"]:
                self.manifest["files"] = written
                write_json(os.path.join(self.root, MANIFEST), self.manifest)
        if remove:  # only the two files of an empty run, and then the folder if nothing else is in it
            for name in (MANIFEST, LOCK):
                p = os.path.join(self.root, name)
                if os.path.exists(p):
                    os.remove(p)
        os.close(self._fd)
        self._fd = None
        if remove:
            try:
                os.rmdir(self.root)
            except OSError:
                pass

    def __del__(self):  # a RunDir dropped without close() still releases its lock
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        # a run that failed in a folder it created, before writing an output, leaves no folder behind
        created = self._created and exc_type is not None
        self.close(remove=created and not any(os.path.lexists(os.path.join(self.root, n)) for n in self.files))
        return False
