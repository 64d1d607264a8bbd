"use strict";
// The official TypeScript client of the Foxglove WebSocket protocol (@foxglove/ws-protocol,
// over the `ws` package), for tests/test_live_view.py:
//
//   node live_client.js URL SUBPROTOCOL TOPIC COUNT
//
// SUBPROTOCOL "default" is the client's own default (FoxgloveClient.SUPPORTED_SUBPROTOCOL).
// Prints one JSON object per line: {"event": "subscribed", "channel": ...} once TOPIC is
// advertised and subscribed to (and a ping sent after the subscription is answered),
// {"event": "messages", "messages": [[log time in ns as a string, base64 payload], ...]}
// after COUNT messages of it (then exits 0), or {"event": "error", "message": ...} on an
// error or a close before that (exit 1). Exit 2 if none of that happened within 120 s:
// the script never outlives its test.
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, subprotocolArg, topic, countArg] = process.argv.slice(2);
const subprotocol =
  subprotocolArg === "default" ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : subprotocolArg;
const count = Number(countArg);

function say(event, exitCode) {
  process.stdout.write(JSON.stringify(event) + "\n", () => {
    if (exitCode !== undefined) {
      process.exit(exitCode);
    }
  });
}

const timer = setTimeout(() => {
  say({ event: "error", message: "timed out after 120 s" }, 2);
}, 120000);

const socket = new WebSocket(url, [subprotocol]);
const client = new FoxgloveClient({ ws: socket });
const messages = [];
let subscription;
let done = false;

client.on("error", (error) => {
  if (!done) {
    done = true;
    say({ event: "error", message: String(error && error.message ? error.message : error) }, 1);
  }
});
client.on("close", (event) => {
  if (!done) {
    done = true;
    say({ event: "error", message: `closed before ${count} messages (code ${event.code})` }, 1);
  }
});
client.on("advertise", (channels) => {
  for (const channel of channels) {
    if (channel.topic === topic && subscription === undefined) {
      subscription = client.subscribe(channel.id);
      // the server reads a connection's frames in order: its pong says it has the
      // subscription (the test lets the run go only then)
      socket.once("pong", () => say({ event: "subscribed", channel }));
      socket.ping();
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  if (done || subscriptionId !== subscription) {
    return;
  }
  const payload = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  messages.push([timestamp.toString(), payload.toString("base64")]);
  if (messages.length === count) {
    done = true;
    clearTimeout(timer);
    client.close();
    say({ event: "messages", messages }, 0);
  }
});
