"""Opens a viewer page in headless Chromium with `#selftest` and returns the page's verdict plus
every console error and uncaught exception, read through the DevTools protocol (over
`--remote-debugging-pipe`, so no port and no Python package beyond the standard library).
Real time, not the virtual time of `--virtual-time-budget`, so the page's load and frame times
are wall-clock. Used by tools/test_viewer.sh.

    python3 tools/viewer/cdp_selftest.py CHROMIUM PAGE.html [TIMEOUT_S]

Prints one JSON object: the page's `#selftest` verdict (`null` if it wrote none in time) and
`console_errors` (console.error/assert calls and uncaught exceptions, as the protocol saw them).
"""

import json
import os
import select
import subprocess
import sys
import time


class Pipe:
    """The DevTools protocol over Chromium's fds 3 (commands in) and 4 (replies, events out)."""

    def __init__(self, browser, extra):
        to_chrome_r, self.to_chrome = os.pipe()
        self.from_chrome, from_chrome_w = os.pipe()

        def fds():  # the child's fds 3 and 4, whatever numbers the pipes got here
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [browser, '--headless=new', '--no-sandbox', '--use-angle=swiftshader',
             '--enable-unsafe-swiftshader', '--no-first-run', '--disable-extensions',
             '--remote-debugging-pipe', *extra, 'about:blank'],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=fds, pass_fds=(3, 4))
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self.buf = b''
        self.next_id = 0
        self.events = []

    def send(self, method, params=None, session=None):
        self.next_id += 1
        msg = {'id': self.next_id, 'method': method, 'params': params or {}}
        if session:
            msg['sessionId'] = session
        os.write(self.to_chrome, json.dumps(msg).encode() + b'\0')
        return self.next_id

    def read(self, timeout):
        """The next message, or None after `timeout` seconds."""
        end = time.time() + timeout
        while b'\0' not in self.buf:
            left = end - time.time()
            if left <= 0 or not select.select([self.from_chrome], [], [], left)[0]:
                return None
            chunk = os.read(self.from_chrome, 1 << 16)
            if not chunk:
                raise RuntimeError('chromium closed the DevTools pipe (did it start?)')
            self.buf += chunk
        msg, self.buf = self.buf.split(b'\0', 1)
        return json.loads(msg)

    def call(self, method, params=None, session=None, timeout=120):
        want = self.send(method, params, session)
        end = time.time() + timeout
        while time.time() < end:
            msg = self.read(end - time.time())
            if msg is None:
                break
            if msg.get('id') == want:
                if 'error' in msg:
                    raise RuntimeError(f'{method}: {msg["error"]}')
                return msg.get('result', {})
            self.events.append(msg)
        raise RuntimeError(f'{method}: no reply in {timeout} s')

    def close(self):
        try:
            self.send('Browser.close')
            self.proc.wait(timeout=10)
        except Exception:
            self.proc.kill()


def main():
    browser, page = sys.argv[1], os.path.abspath(sys.argv[2])
    timeout = float(sys.argv[3]) if len(sys.argv) > 3 else 90
    cdp = Pipe(browser, ['--window-size=1400,800'])
    try:
        target = cdp.call('Target.createTarget', {'url': 'about:blank'})['targetId']
        session = cdp.call('Target.attachToTarget', {'targetId': target, 'flatten': True})['sessionId']
        cdp.call('Runtime.enable', session=session)
        cdp.call('Page.enable', session=session)
        cdp.call('Emulation.setDeviceMetricsOverride',
                 {'width': 1400, 'height': 800, 'deviceScaleFactor': 1, 'mobile': False}, session=session)
        cdp.call('Page.navigate', {'url': 'file://' + page + '#selftest'}, session=session)
        verdict = None
        end = time.time() + timeout
        probe = "(document.getElementById('selftest') || {}).textContent || ''"
        while time.time() < end:
            r = cdp.call('Runtime.evaluate', {'expression': probe, 'returnByValue': True}, session=session)
            text = r.get('result', {}).get('value', '')
            if text:
                verdict = json.loads(text)
                break
            time.sleep(0.25)
        # drain events that arrived meanwhile
        while (msg := cdp.read(0.2)) is not None:
            cdp.events.append(msg)
    finally:
        cdp.close()
    errors = []
    for e in cdp.events:
        method, params = e.get('method'), e.get('params', {})
        if method == 'Runtime.consoleAPICalled' and params.get('type') in ('error', 'assert'):
            errors.append(' '.join(str(a.get('value', a.get('description', ''))) for a in params.get('args', [])))
        elif method == 'Runtime.exceptionThrown':
            d = params.get('exceptionDetails', {})
            errors.append(d.get('exception', {}).get('description') or d.get('text', 'exception'))
    print(json.dumps({'verdict': verdict, 'console_errors': errors}))


if __name__ == '__main__':
    main()
