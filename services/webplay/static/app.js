// The player's page: a view of the game the conductor publishes, and the human's actions.
// It never shows a position the camera has not confirmed: a move made here snaps back and is
// shown as sent until the game's view, confirmed by vision, comes back with it played.
import {Chessboard, COLOR, INPUT_EVENT_TYPE, FEN} from "/static/vendor/cm-chessboard/src/Chessboard.js"
import {Markers, MARKER_TYPE} from "/static/vendor/cm-chessboard/src/extensions/markers/Markers.js"
import {PromotionDialog, PROMOTION_DIALOG_RESULT_TYPE} from "/static/vendor/cm-chessboard/src/extensions/promotion-dialog/PromotionDialog.js"
import {Arrows, ARROW_TYPE} from "/static/vendor/cm-chessboard/src/extensions/arrows/Arrows.js"

const token = new URLSearchParams(location.search).get("token") || ""
const $ = (id) => document.getElementById(id)
const board = new Chessboard($("board"), {
    position: FEN.empty, assetsUrl: "/static/vendor/cm-chessboard/assets/",
    style: {animationDuration: 150},
    extensions: [{class: Markers}, {class: PromotionDialog}, {class: Arrows}],
})
let view = null
let role = "watcher"
let offerArmed = false
let ws = null
let clockTimer = null
const ACTIVITY = {starting: "setting up the board", thinking: "thinking", moving: "moving",
    verifying: "checking the board with the camera", waiting_for_you: "waiting for you",
    halted: "halted", over: "game over"}

function humanColor(v) {
    if (v.white === "human" && v.black !== "human") return "white"
    if (v.black === "human" && v.white !== "human") return "black"
    return v.fen.split(" ")[1] === "w" ? "white" : "black"  // both human: the side to move
}

function say(text, refused = false) {
    $("message").textContent = text
    $("message").className = refused ? "refused" : ""
}

function send(message) {
    if (!ws || ws.readyState !== WebSocket.OPEN) { say("not connected", true); return }
    ws.send(JSON.stringify({...message, token}))
}

function act(action, move = "") {
    if (!view) return
    send({type: "action", action, move, game_id: view.game_id, ply: view.ply})
}

function legalFrom(square) {
    return (view ? view.legal_moves_uci : []).filter((m) => m.startsWith(square))
}

function onMoveInput(event) {
    if (event.type === INPUT_EVENT_TYPE.moveInputStarted) {
        const moves = legalFrom(event.squareFrom)
        board.removeMarkers(MARKER_TYPE.dot)
        for (const m of moves) board.addMarker(MARKER_TYPE.dot, m.slice(2, 4))
        return moves.length > 0
    }
    if (event.type === INPUT_EVENT_TYPE.moveInputCanceled) {
        board.removeMarkers(MARKER_TYPE.dot)
        return
    }
    if (event.type === INPUT_EVENT_TYPE.validateMoveInput) {
        board.removeMarkers(MARKER_TYPE.dot)
        const uci = event.squareFrom + event.squareTo
        const moves = legalFrom(event.squareFrom).filter((m) => m.slice(2, 4) === event.squareTo)
        if (moves.length === 0) {
            say(`${uci} is not a legal move here`, true)
            return false  // snaps back
        }
        if (moves.length > 1) {  // a promotion: pick the piece
            const color = humanColor(view) === "white" ? COLOR.white : COLOR.black
            board.showPromotionDialog(event.squareTo, color, (result) => {
                if (result.type === PROMOTION_DIALOG_RESULT_TYPE.pieceSelected) {
                    sendMove(uci + result.piece.charAt(1))
                } else {
                    say("promotion cancelled")
                }
            })
            return false
        }
        sendMove(uci)
        return false  // the page shows the move once the camera has confirmed it
    }
}

function sendMove(uci) {
    board.disableMoveInput()
    board.removeArrows()
    board.addArrow(ARROW_TYPE.info, uci.slice(0, 2), uci.slice(2, 4))
    say(`sent ${uci}${offerArmed ? " with a draw offer" : ""}: waiting for the hand and the camera`)
    act(offerArmed ? "draw_offer" : "move", uci)
    offerArmed = false
    $("offer").classList.remove("armed")
}

function clockText(s) {
    s = Math.max(0, Math.floor(s))
    const h = Math.floor(s / 3600), m = Math.floor(s / 60) % 60, sec = s % 60
    return `${h}:${String(m).padStart(2, "0")}:${String(sec).padStart(2, "0")}`
}

function drawClocks() {
    if (!view) return
    const bottom = humanColor(view), top = bottom === "white" ? "black" : "white"
    for (const [id, color] of [["clock-top", top], ["clock-bottom", bottom]]) {
        const el = $(id)
        if (!(color in view.clocks_s)) { el.textContent = ""; continue }
        let left = view.clocks_s[color]
        const running = view.clock_running === color
        if (running) left -= Date.now() / 1000 - view.wall_time_s
        el.textContent = `${color === "white" ? "White" : "Black"} ${clockText(left)}`
        el.classList.toggle("running", running)
    }
}

function showView(v) {
    const first = !view || view.game_id !== v.game_id
    view = v
    const mine = humanColor(v)
    if (first) board.setOrientation(mine === "white" ? COLOR.white : COLOR.black)
    board.setPosition(v.fen, true)
    board.removeMarkers()
    board.removeArrows()
    if (v.last_move_uci) {
        board.addMarker(MARKER_TYPE.square, v.last_move_uci.slice(0, 2))
        board.addMarker(MARKER_TYPE.square, v.last_move_uci.slice(2, 4))
    }
    if (v.check_square) board.addMarker(MARKER_TYPE.circleDanger, v.check_square)
    board.disableMoveInput()
    const myTurn = v.activity === "waiting_for_you" && role === "player" && v.legal_moves_uci.length > 0
    if (myTurn) board.enableMoveInput(onMoveInput, v.fen.split(" ")[1] === "w" ? COLOR.white : COLOR.black)
    for (const id of ["claim", "offer", "resign"]) $(id).disabled = !myTurn
    $("activity").textContent = ACTIVITY[v.activity] || v.activity
    $("activity").className = v.activity
    $("detail").textContent = v.activity === "over" ? v.draw_offer
        : [v.detail, v.draw_offer].filter(Boolean).join(" · ")
    $("engines").textContent = Object.entries(v.engines).map(([c, e]) => `${c}: ${e}`).join("; ")
    $("result").textContent = v.result !== "*" ? `${v.result}: ${v.termination_text}` : ""
    const startsBlack = v.start_fen.split(" ")[1] === "b"
    const moveNo = parseInt(v.start_fen.split(" ")[5] || "1", 10)
    $("moves").innerHTML = ""
    if (startsBlack && v.san_moves.length) $("moves").appendChild(document.createElement("li"))
    v.san_moves.forEach((san, i) => {
        const li = document.createElement("li")
        const ply = i + (startsBlack ? 1 : 0)
        const no = moveNo + Math.floor(ply / 2)
        li.textContent = ply % 2 === 0 ? `${no}. ${san}` : `${no}… ${san}`
        $("moves").appendChild(li)
    })
    drawClocks()
}

function connect() {
    ws = new WebSocket(`ws://${location.host}/ws`)
    ws.onopen = () => {
        $("connection").textContent = "connected"
        ws.send(JSON.stringify({type: "hello", token}))
    }
    ws.onclose = () => {
        $("connection").textContent = "disconnected: reconnecting"
        setTimeout(connect, 1000)
    }
    ws.onmessage = (e) => {
        const msg = JSON.parse(e.data)
        if (msg.type === "hello" && msg.rerun_url) {
            $("rerun").src = msg.rerun_url
            $("rerun-box").hidden = false
        } else if (msg.type === "role") {
            role = msg.role
            $("role").textContent = role === "player" ? "you hold the move" : "watching"
            if (msg.reason) say(msg.reason, role !== "player")
            if (view) showView(view)
        } else if (msg.type === "view") {
            showView(msg.view)
        } else if (msg.type === "image") {
            if (msg.kind === "overlay" || !$("camera").dataset.overlay) {
                $("camera").src = `data:image/png;base64,${msg.png_b64}`
                $("camera-caption").textContent = msg.kind === "overlay"
                    ? "camera, with vision's overlay of the last move" : "camera: the board as confirmed"
                if (msg.kind === "overlay") $("camera").dataset.overlay = "1"
            }
        } else if (msg.type === "accepted") {
            say(msg.detail)
        } else if (msg.type === "refused") {
            say(`refused (${msg.code}): ${msg.reason}`, true)
            if (view) showView(view)  // an illegal move snaps back
        }
    }
}

$("claim").onclick = () => act("draw_claim")
$("resign").onclick = () => { if (confirm("Resign the game?")) act("resign") }
$("offer").onclick = () => {
    offerArmed = !offerArmed
    $("offer").classList.toggle("armed", offerArmed)
    say(offerArmed ? "your next move goes with a draw offer" : "")
}
clockTimer = setInterval(drawClocks, 250)
connect()
